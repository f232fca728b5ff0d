"""Roots on the strain path, shared by the one-shape (:class:`.critical.Reversal`) and the batch
(:mod:`.critical_batch`) computations of the critical shear: a quintic Hermite start from the
exact residual and its two strain derivatives at the bracket ends, then safeguarded Newton whose
iterates each integrate the strain ODE from the bracket's left end (the derivative along the path
is exact: each residual depends on gamma only through A(gamma)).
"""

from __future__ import annotations

from functools import cache

import numpy as np

from jamctl.errors import SolverError
from jamctl.model import strain
from jamctl.model.columns import on_columns
from jamctl.solvers.strain_scan import CHUNK_POINTS  # its stacked integrator is reused


@cache
def _probe(tol: float, method: str, steps: int, n: int):
    """:func:`jamctl.model.strain.probe_function` mapped over ``n`` problems."""
    return strain.probe_function(tol, method, steps).map(n)


def _evaluate(a_lo, par, tol, method, steps, stacked) -> np.ndarray:
    """``[a(h); tau_cr, g, g2, g3]`` (7, P) of each problem ``h = par[0]`` past ``a_lo``."""
    P = a_lo.shape[1]
    if not (stacked and method == "cvodes"):
        return np.array(_probe(tol, method, steps, P)(a_lo, par))
    a = strain.stacked_grid(a_lo, par, tol, CHUNK_POINTS, columns=max(stacked, P))[:, :, -1]
    fn = strain.strain_functions("planar")
    return np.vstack([a, on_columns(fn.derivs, P, a, par[1:2], par[2:])[0]])


# quintic Hermite basis on [0, 1] (values, first and second derivatives at both ends);
# rows: coefficients of t^0 .. t^5
_QH = np.array(
    [
        [1, 0, 0, -10, 15, -6],
        [0, 1, 0, -6, 8, -3],
        [0, 0, 0.5, -1.5, 1.5, -0.5],
        [0, 0, 0, 10, -15, 6],
        [0, 0, 0, -4, 7, -3],
        [0, 0, 0, 0.5, -1, 0.5],
    ]
)


def hermite_roots(g0, g1, e0, e1) -> np.ndarray:
    """Roots in [g0, g1] (arrays, one per problem) of the quintic Hermite interpolants of r from
    ``e = (r, r', r'')`` at both ends (rows of ``e0``, ``e1``: error O(h^6), so the Newton
    iterations that follow start converged to ~1e-9); safeguarded Newton on each polynomial
    (Horner), all problems at once, each stopped when its step falls below 1e-15."""
    g0, g1 = np.asarray(g0, float), np.asarray(g1, float)
    e0, e1 = np.asarray(e0, float), np.asarray(e1, float)
    h = g1 - g0
    w = np.stack([e0[0], h * e0[1], h * h * e0[2], e1[0], h * e1[1], h * h * e1[2]], axis=1)
    c = w @ _QH  # (P, 6): coefficients of t^0 .. t^5
    with np.errstate(divide="ignore", invalid="ignore"):
        th = np.where(e0[0] != e1[0], e0[0] / (e0[0] - e1[0]), 0.5)
    lo, hi = np.zeros_like(th), np.ones_like(th)
    live = np.ones(th.shape, bool)
    for _ in range(30):
        p = dp = np.zeros_like(th)
        for ck in c.T[::-1]:
            dp = dp * th + p
            p = p * th + ck
        same = (p > 0) == (e0[0] > 0)
        lo = np.where(live & same, th, lo)
        hi = np.where(live & ~same, th, hi)
        with np.errstate(divide="ignore", invalid="ignore"):
            nxt = np.where(dp != 0, th - p / dp, 0.5 * (lo + hi))
        nxt = np.where((lo <= nxt) & (nxt <= hi), nxt, 0.5 * (lo + hi))
        stop = live & (np.abs(nxt - th) < 1e-15)
        th = np.where(live & ~stop, nxt, th)
        live &= ~stop
        if not live.any():
            break
    return g0 + th * h


def _residual(D, level, tau_s) -> np.ndarray:
    """Residual and its two strain derivatives (3, P) from ``D = [tau_cr, g, g2, g3]`` (rows,
    one column per problem): the slope g where ``level`` is NaN (extrema), else
    ``tau_cr/tau_cr^s - level``."""
    D = np.asarray(D, float)
    slope = np.isnan(level)
    return np.where(slope, D[1:4], np.vstack([D[0] / tau_s - np.where(slope, 0.0, level),
                                              D[1] / tau_s, D[2] / tau_s]))  # fmt: skip


def newton_roots(
    q, tol, lo, hi, a_lo, D_lo, D_hi, level, tau_s, what, s=1.0, method="cvodes", steps=0,
    stacked=0,
):  # fmt: skip
    """Roots for P problems at once (columns) on the strain path in direction ``s``: the quintic
    Hermite start on the bracket [lo, hi], then safeguarded Newton (bisection of the sign bracket
    after 12 steps), each iterate integrated from the bracket's left end ``a_lo``. The residual
    is the slope ``g = dtau_cr/dgamma`` (extrema; ``level`` NaN) or ``tau_cr/tau_cr^s - level``.
    ``q`` (Q_SIZE, P): the strain-model parameters per problem; ``stacked`` (>= P, CVODES only):
    each iterate integrates all problems as one system of that many shapes
    (:func:`jamctl.model.strain.stacked_grid`, the batch's integrator reused) instead of one
    CVODES run per problem. Returns ``(gamma, state, [tau_cr, g, g2, g3])``."""
    P = len(lo)
    e_lo, e_hi = _residual(D_lo, level, tau_s), _residual(D_hi, level, tau_s)
    g = hermite_roots(lo, hi, e_lo, e_hi)
    sign_lo = np.sign(e_lo[0])
    lo_b, hi_b = lo.copy(), hi.copy()
    out_g, out_a, out_D = np.full(P, np.nan), np.zeros((3, P)), np.zeros((4, P))
    active = np.arange(P)
    for it in range(80):
        if not len(active):
            return out_g, out_a, out_D
        par = np.vstack([g[active] - lo[active], np.full(len(active), s), q[:, active]])
        v = _evaluate(a_lo[:, active], par, tol, method, steps, stacked)
        if not np.isfinite(v).all():
            raise SolverError(f"{what}: non-finite state on the strain path")
        a_g, D_g = v[:3], v[3:]
        lev = level[active]
        ts = tau_s[active]
        r = np.where(np.isnan(lev), D_g[1], D_g[0] / ts - lev)
        dr = np.where(np.isnan(lev), D_g[2], D_g[1] / ts)
        done = r == 0
        same = np.sign(r) == sign_lo[active]
        lo_b[active] = np.where(same, g[active], lo_b[active])
        hi_b[active] = np.where(same, hi_b[active], g[active])
        with np.errstate(divide="ignore", invalid="ignore"):
            g_new = np.where(dr != 0, g[active] - r / dr, np.nan)
        newton = (lo_b[active] <= g_new) & (g_new <= hi_b[active]) & (it < 12)
        g_new = np.where(newton, g_new, 0.5 * (lo_b[active] + hi_b[active]))
        scale = np.maximum(1.0, np.abs(g_new))
        narrow = hi_b[active] - lo_b[active] <= 0.1 * tol * scale
        small = newton & (np.abs(g_new - g[active]) <= 1e-2 * np.sqrt(tol) * scale)
        finish = done | narrow | small
        value = np.where(done, g[active], g_new)
        out_g[active[finish]] = value[finish]
        out_a[:, active[finish]] = a_g[:, finish]
        out_D[:, active[finish]] = D_g[:, finish]
        g[active] = g_new
        active = active[~finish]
    raise SolverError(f"{what}: Newton on the strain did not converge (rg={q[0, active[0]]})")
