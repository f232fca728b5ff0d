"""The NLP form of ``tau_cr^max`` (``method = "nlp"``, a check of the Newton answer):
``max_gamma tau_cr(A(gamma))`` over the bracket, by IPOPT through the CVODES integrator."""

from __future__ import annotations

from functools import cache

import casadi as ca
import numpy as np

from jamctl.errors import SolverError
from jamctl.model import strain


def nlp_maximum(rev, k: int):
    """``(gamma, state, [tau_cr, g, g2, g3])`` at the maximum in the grid bracket
    ``[gamma_k, gamma_k+1]`` of ``rev.scan`` (``rev``: a :class:`.critical.Reversal`; not
    imported here, so the two modules do not import each other)."""
    gam, X = rev.scan.gamma, rev.scan.states
    lo, hi = gam[k], gam[k + 1]
    solver = _nlp_solver(rev.tol)
    par = np.r_[X[k], rev.s, rev.q, rev.tau_s]
    sol = solver(x0=0.5 * (hi - lo), lbx=0.0, ubx=hi - lo, p=par)
    st = solver.stats()
    if not st["success"]:
        raise SolverError(f"tau_cr^max NLP: IPOPT {st['return_status']} (rg={rev.rg})")
    h = float(sol["x"])
    a, D = rev._probe(X[k], h)
    return lo + h, a, D


@cache
def _nlp_solver(tol: float):
    """IPOPT on ``min_h -tau_cr(step(a_lo, h))/tau_cr^s``, parameters [a_lo, s, q, tau_s]."""
    step, _ = strain._integrators("planar", tol, 1)
    fn = strain.strain_functions("planar")
    h = ca.MX.sym("h")
    par = ca.MX.sym("par", 5 + strain.Q_SIZE)
    a_lo, s, q, tau_s = par[0:3], par[3], par[4 : 4 + strain.Q_SIZE], par[4 + strain.Q_SIZE]
    a = step(x0=a_lo, p=ca.vertcat(h, s, q))["xf"]
    f = -fn.tau_cr(a, s, q) / tau_s
    opts = {
        "ipopt.print_level": 0,
        "show_eval_warnings": False,  # NaN trial points are IPOPT's to handle, not a flood
        "print_time": False,
        "ipopt.tol": 1e-14,
        "ipopt.sb": "yes",
        "ipopt.hessian_approximation": "limited-memory",
        "ipopt.max_iter": 200,
    }
    return ca.nlpsol("tau_cr_max", "ipopt", {"x": h, "p": par, "f": f}, opts)
