"""Independent NumPy/SciPy implementations of the layer model, for baselines and checks: a
standalone module (NumPy and SciPy only), imported by the peer scripts beside it and, through
:mod:`jamctl.bench.baselines`, by jamctl's checks.

The algebraic variables (p, u per cell) are eliminated with their closed form (docs: The
model), so the layer becomes an ODE in the cell orientations that ``scipy.integrate.solve_ivp``
can integrate (BDF with the block-tridiagonal Jacobian sparsity, or LSODA). Nothing here calls
CasADi or imports jamctl.
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy.sparse import block_diag, diags, kron

#: The constants of Eq. (5) as printed.
PRINTED = {"lambda_k": 5.5, "psi_c": 0.85, "psi_k": 4.0, "eta_c": 0.746, "eta_k": 4.266}


def shape_functions(rg, c=None):
    """Eq. (5), NumPy, with constants ``c`` (missing ones: the printed values)."""
    c = {**PRINTED, **(c or {})}
    rg = np.asarray(rg, float)
    return (
        (2 / np.pi) * np.arctan(c["lambda_k"] * rg),
        c["psi_c"] * np.exp(-c["psi_k"] * rg**2),
        c["eta_c"] * np.arctan(c["eta_k"] * np.abs(rg)),
    )


def steady_state(rg, s=-1.0, c=None):
    """Steady orientation (planar) in direction s: long ``solve_ivp`` + ``fsolve`` polish."""
    from scipy.integrate import solve_ivp
    from scipy.optimize import fsolve

    lam, psi, _ = (float(v) for v in shape_functions(rg, c))
    f = lambda a: strain_rate(a, s, lam, psi)  # noqa: E731
    a = solve_ivp(lambda g, y: f(y), (0, 200), [1 / 3, 1 / 3, 0.0], rtol=1e-10, atol=1e-12,
                  method="LSODA").y[:, -1]  # fmt: skip
    with warnings.catch_warnings():  # "not making good progress": already at round-off
        warnings.simplefilter("ignore", RuntimeWarning)
        return fsolve(f, a, xtol=1e-14)


def held_run(rg, level, t, c=None, mu_s=0.38, mu_1=45.2, beta=1.0, H_over_d=10.0,
             coupling=True, rtol=1e-11):  # fmt: skip
    """A homogeneous reversal at t_hat = 0 from steady shear at -level to +level, held:
    ``(shear_rate, gamma)`` at times ``t`` (the ODE form, ``solve_ivp`` LSODA; SciPy only)."""
    from scipy.integrate import solve_ivp

    a0 = steady_state(rg, -1.0, c)
    eta = float(shape_functions(rg, c)[2])
    tau = level * critical_shear(a0, -1.0, eta, mu_s, coupling)
    L = LayerODE(1, rg, tau, 1.0, mu_s, mu_1, beta, H_over_d, 0.0, coupling, c)

    def rhs(_, y):
        return np.r_[L(0.0, y[:3]), L.rates(y[:3].reshape(1, 3))[0]]

    sol = solve_ivp(rhs, (0, float(np.max(t))), np.r_[a0, 0.0], method="LSODA", rtol=rtol,
                    atol=rtol * 1e-2, t_eval=t)  # fmt: skip
    return L.rates(sol.y[:3].T), sol.y[3]


def reversal_curves(rg, gammas, c=None, mu_s=0.38, coupling=True, rtol=1e-12, method="DOP853"):
    """``tau_cr/tau_cr^s`` and ``A_p/A_p^s`` at strains ``gammas`` after a reversal from the
    steady state in -x, with Eq. (5) constants ``c``: steady state by a long ``solve_ivp``
    integration polished by ``fsolve``, the path by ``solve_ivp`` (``method``; SciPy only)."""
    from scipy.integrate import solve_ivp
    from scipy.optimize import fsolve

    lam, psi, eta = (float(v) for v in shape_functions(rg, c))
    f = lambda a, s: strain_rate(a, s, lam, psi)  # noqa: E731
    a = solve_ivp(lambda g, y: f(y, -1.0), (0, 200), [1 / 3, 1 / 3, 0.0], rtol=1e-10,
                  atol=1e-12, method="LSODA").y[:, -1]  # fmt: skip
    with warnings.catch_warnings():  # "not making good progress": already at round-off
        warnings.simplefilter("ignore", RuntimeWarning)
        a = fsolve(lambda x: f(x, -1.0), a, xtol=1e-14)
    tau_s = critical_shear(a, -1.0, eta, mu_s, coupling)
    g = np.asarray(gammas, float)
    sol = solve_ivp(lambda t, y: f(y, 1.0), (0, float(g.max())), a, method=method,
                    rtol=rtol, atol=rtol * 1e-2, t_eval=g)  # fmt: skip
    X = sol.y.T
    return (
        critical_shear(X, 1.0, eta, mu_s, coupling) / tau_s,
        (X[:, 0] + X[:, 1]) / (a[0] + a[1]),
    )


def strain_rate(a, s, lam, psi):
    """Eq. (2) per unit strain, planar ``a = [A_xx, A_yy, A_xy]`` (last axis), Jeffery sign:
    ``dA/dgamma = W A - A W + lam [A D + D A - 2 (A:D) A] - psi (A - I/3)`` with
    ``D = s (e_x e_y + e_y e_x)/2``, ``W = s (e_x e_y - e_y e_x)/2``. The one NumPy reference
    of Eq. (2): the layer baseline and the critical-shear baseline both use it."""
    a = np.asarray(a, float)
    axx, ayy, axy = a[..., 0], a[..., 1], a[..., 2]
    AD = s * axy  # A:D
    wxx, wyy, wxy = s * axy, -s * axy, 0.5 * s * (ayy - axx)  # W A - A W
    dxx, dyy, dxy = s * axy, s * axy, 0.5 * s * (axx + ayy)  # A D + D A
    fxx = wxx + lam * (dxx - 2 * AD * axx) - psi * (axx - 1 / 3)
    fyy = wyy + lam * (dyy - 2 * AD * ayy) - psi * (ayy - 1 / 3)
    fxy = wxy + lam * (dxy - 2 * AD * axy) - psi * axy
    return np.stack([fxx, fyy, fxy], axis=-1)


def critical_shear(a, s, eta, mu_s, coupling):
    """Eq. (7) in units of sigma_n, planar ``a``: ``p_cr mu_s (1 - eta A_p)`` with
    ``p_cr = 1/(1 + c (2/3) eta mu_s s A_xy)`` from sigma_yy = -sigma_n (c = 1 coupled)."""
    a = np.asarray(a, float)
    p = 1.0 / (1.0 + (1.0 if coupling else 0.0) * (2 / 3) * eta * mu_s * s * a[..., 2])
    return p * mu_s * (1 - eta * (a[..., 0] + a[..., 1]))


class LayerODE:
    """Planar layer of N cells under constant traction ``tau_abs`` (sigma_n units), sign ``s``."""

    def __init__(self, cells, rg, tau_abs, s, mu_s, mu_1, beta, H_over_d, alpha, coupling, c=None):
        self.N = cells
        self.lam, self.psi, self.eta = shape_functions(np.broadcast_to(rg, (cells,)), c)
        self.tau, self.s = tau_abs, s
        self.mu_s, self.mu_1, self.beta, self.Hd = mu_s, mu_1, beta, H_over_d
        self.kappa = alpha / H_over_d**2
        self.c = 1.0 if coupling else 0.0
        self.nfev = 0

    def rates(self, a):
        """Closed-form cell rates omega = d gamma / d t_hat (0 where jammed)."""
        axx, ayy, axy = a[:, 0], a[:, 1], a[:, 2]
        c = 1 - self.eta * (axx + ayy)
        k = self.c * (2 / 3) * self.eta * self.s * axy
        p = 1 - k * self.tau / c
        mu = self.tau / (c * p)
        fr = np.maximum((mu - self.mu_s) / self.mu_1, 0.0)
        with np.errstate(invalid="ignore"):  # p < 0 (no flowing state): NaN, and the
            return self.Hd * fr ** (1 / self.beta) * np.sqrt(p)  # step is rejected

    def local(self, a):
        """dA/dgamma per cell (Eq. 2, Jeffery sign), planar components."""
        return strain_rate(a, self.s, self.lam, self.psi)

    def __call__(self, t, y):
        self.nfev += 1
        a = y.reshape(self.N, 3)
        om = self.rates(a)
        out = om[:, None] * self.local(a)
        if self.N > 1:
            dy = 2.0 / self.N
            w = 0.5 * (om[1:] + om[:-1])
            flux = self.kappa * w[:, None] * (a[1:] - a[:-1]) / dy
            div = np.zeros_like(a)
            div[:-1] += flux / dy
            div[1:] -= flux / dy
            out = out + div
        return out.ravel()

    def jac_sparsity(self):
        """Block-tridiagonal pattern (3x3 blocks): cells couple to their neighbours."""
        band = diags([1.0, 1.0, 1.0], [-1, 0, 1], shape=(self.N, self.N))
        return kron(band, np.ones((3, 3))) if self.N > 1 else block_diag([np.ones((3, 3))])
