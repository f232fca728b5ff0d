"""Exact sensitivities of the critical-shear answers: derivatives of tau_cr^max,
gamma at the maximum, tau_cr^min, gamma at the minimum and gamma_cr(level) with respect to r_g,
mu_s and every Eq. (5) entry, by the implicit-function theorem on the root systems.

With ``f(gamma, theta) = tau_cr(A(gamma; theta); theta) / tau_cr^s(theta)`` and ``f' = df/dgamma``
(one CasADi graph: steady state by the rootfinder, the path by CVODES, both differentiable,
:func:`jamctl.solvers.calibration._point_function`):

* extremum ``f'(gamma*, theta) = 0``: ``d f(gamma*)/d theta = df/d theta`` (envelope theorem) and
  ``d gamma*/d theta = -(df'/d theta)/(df'/d gamma)``;
* level crossing ``f(gamma_cr, theta) = level``:
  ``d gamma_cr/d theta = -(df/d theta)/(df/d gamma)``.

Where a derivative does not exist it is null with a reason: a maximum at the reversal itself
(gamma* = 0: the maximum is the jump, it moves with the parameters but gamma* stays 0), a level
that is never reached or reached at once (gamma_cr null or 0), and a vanishing denominator
(a flat tau_cr, e.g. eta = 0 or lambda = 0).
"""

from __future__ import annotations

import numpy as np

from jamctl import interrupt
from jamctl.errors import SolverError
from jamctl.io.validate import level_key
from jamctl.model import equations as model
from jamctl.model import strain
from jamctl.solvers import calibration as cal

#: Parameters (scene keys) and their index in the strain model's q.
PARAMETERS = {n: strain.Q_INDEX[n] for n in ("rg", "mu_s", "lambda_k", "psi_c", "psi_k",
                                             "eta_c", "eta_k", "lam", "psi", "eta",
                                             "rate_scale")}  # fmt: skip


def _names(q) -> list[str]:
    """The parameters that enter at this q (a factor given directly replaces its constants)."""
    out = ["rg", "mu_s", "lambda_k", "psi_c", "psi_k", "eta_c", "eta_k"]
    for name, consts in (("lam", ("lambda_k",)), ("psi", ("psi_c", "psi_k")),
                         ("eta", ("eta_c", "eta_k"))):  # fmt: skip
        if q[strain.Q_INDEX[name] - 1] == 1.0:  # the factor's weight: given directly
            out = [n for n in out if n not in consts] + [name]
    return out + ["rate_scale"]


def critical_sensitivities(record: dict, q, levels) -> dict:
    """``{quantity: {parameter: derivative or None}}`` and ``notes`` for one shape's record
    (the fields of ``jamctl critical --json``) at strain-model parameters ``q``."""
    q = np.asarray(q, float)
    rg = float(q[0])
    names = _names(q)
    idx = [PARAMETERS[n] for n in names]
    guess = cal._guess(rg, q)
    F, JF = cal._point_function(), cal._point_jacobian()

    def partials(g):
        try:
            f = np.array(F(q, guess, g)).ravel()
            Jq, Jg = (np.array(M) for M in JF(q, guess, g))
        except RuntimeError as err:  # CVODES or the rootfinder inside the graph failed
            interrupt.check(err)
            raise SolverError(f"sensitivities at rg = {rg:g}, gamma = {g:.6g}: the strain path "
                              "or its derivatives could not be computed") from None  # fmt: skip
        return f, Jq[:, idx], Jg.ravel()

    def implicit(key, num, den, why):
        """``-num/den`` by parameter, or null with a note where ``den`` vanishes (a flat
        tau_cr, e.g. eta = 0: the extremum's place or the crossing does not move smoothly)."""
        if den != 0 and np.isfinite(den) and np.isfinite(num).all():
            return dict(zip(names, map(float, -num / den)))
        notes[key] = f"{why} is 0 there: no derivative"
        return dict.fromkeys(names)

    out, notes = {}, {}
    for key, gkey in (("tau_cr_max_ratio", "gamma_at_max"), ("tau_cr_min_ratio", "gamma_at_min")):
        g = record.get(gkey)
        if g is None:
            continue
        f, Jq, Jg = partials(g)
        out[key] = dict(zip(names, map(float, Jq[0])))  # envelope (or the jump at gamma = 0)
        if g > 0:
            out[gkey] = implicit(gkey, Jq[1], Jg[1], "d2(tau_cr/tau_cr^s)/dgamma2")
        else:
            out[gkey] = dict.fromkeys(names)
            notes[gkey] = "the maximum is the jump at the reversal (gamma = 0): no derivative"
    for lv in levels:
        key = f"gamma_cr.{level_key(lv)}"
        g = record["gamma_cr"].get(level_key(lv))
        if g is None or g == 0.0:
            out[key] = dict.fromkeys(names)
            notes[key] = (
                "the level is never reached" if g is None else "reached at once (gamma_cr = 0)"
            ) + ": no derivative"
            continue
        f, Jq, Jg = partials(g)
        out[key] = implicit(key, Jq[0], Jg[0], "d(tau_cr/tau_cr^s)/dgamma")
    out["notes"] = notes
    return out


def q_vector(rg: float, mu_s: float, coupling: bool, shape=model.DEFAULT_SHAPE) -> np.ndarray:
    return np.asarray(strain._q(rg, mu_s, coupling, shape), float)
