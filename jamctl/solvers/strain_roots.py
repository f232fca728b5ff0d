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


@cache
def _probe(tol: float, method: str, steps: int, n: int):
    """:func:`jamctl.model.strain.probe_function` mapped over ``n`` problems."""
    return strain.probe_function(tol, method, steps).map(n)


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


def hermite_root(g0, g1, e0, e1):
    """Root in [g0, g1] of the quintic Hermite interpolant of r from ``e = (r, r', r'')`` at both
    ends (error O(h^6): the Newton iterations that follow start converged to ~1e-9)."""
    h = g1 - g0
    w = np.array([e0[0], h * e0[1], h * h * e0[2], e1[0], h * e1[1], h * h * e1[2]])
    c = (w @ _QH).tolist()
    th = e0[0] / (e0[0] - e1[0]) if e0[0] != e1[0] else 0.5
    lo, hi = 0.0, 1.0
    for _ in range(30):  # safeguarded Newton on the polynomial (Horner)
        p = dp = 0.0
        for ck in reversed(c):
            dp = dp * th + p
            p = p * th + ck
        if (p > 0) == (e0[0] > 0):
            lo = th
        else:
            hi = th
        nxt = th - p / dp if dp != 0 else 0.5 * (lo + hi)
        if not lo <= nxt <= hi:
            nxt = 0.5 * (lo + hi)
        if abs(nxt - th) < 1e-15:
            break
        th = nxt
    return g0 + th * h


def _residual(D, level, tau_s):
    """Residual and its two strain derivatives from ``D = [tau_cr, g, g2, g3]`` (rows)."""
    if level is None:
        return D[1], D[2], D[3]
    return D[0] / tau_s - level, D[1] / tau_s, D[2] / tau_s


def newton_roots(
    q, tol, lo, hi, a_lo, D_lo, D_hi, level, tau_s, what, s=1.0, method="cvodes", steps=0
):
    """Roots for P problems at once (columns) on the strain path in direction ``s``: the quintic
    Hermite start on the bracket [lo, hi], then safeguarded Newton (bisection of the sign bracket
    after 12 steps), each iterate integrated from the bracket's left end ``a_lo``. The residual
    is the slope ``g = dtau_cr/dgamma`` (extrema; ``level`` NaN) or ``tau_cr/tau_cr^s - level``.
    ``q = [rg, mu_s, coupling]`` per problem; returns ``(gamma, state, [tau_cr, g, g2, g3])``."""
    P = len(lo)
    e_lo = [
        _residual(D_lo[:, i], None if np.isnan(level[i]) else level[i], tau_s[i]) for i in range(P)
    ]
    e_hi = [
        _residual(D_hi[:, i], None if np.isnan(level[i]) else level[i], tau_s[i]) for i in range(P)
    ]
    g = np.array([hermite_root(lo[i], hi[i], e_lo[i], e_hi[i]) for i in range(P)])
    sign_lo = np.sign([e[0] for e in e_lo])
    lo_b, hi_b = lo.copy(), hi.copy()
    out_g, out_a, out_D = np.full(P, np.nan), np.zeros((3, P)), np.zeros((4, P))
    active = np.arange(P)
    for it in range(80):
        if not len(active):
            return out_g, out_a, out_D
        par = np.vstack([g[active] - lo[active], np.full(len(active), s), q[:, active]])
        v = np.array(_probe(tol, method, steps, len(active))(a_lo[:, active], par))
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
