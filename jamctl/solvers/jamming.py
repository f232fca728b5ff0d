"""Jamming decided by the stress (Eq. 7): the criterion, and its exact strain-space decision.

Criterion (docs: The model): a cell is *jammed* when its stress margin

    m = |tau_b| / tau_cr(A) - 1

has fallen to the tolerance ``jam_margin`` (eps). It is then a rigid block (rate 0, A frozen, no
orientational flux) and flows again when the traction exceeds tau_cr of its frozen orientation
by the tolerance, ``m > eps (1 + UNJAM_SLACK)``: a cell frozen at ``m = eps`` and reloaded to the
same traction stays jammed (no chattering). ``m`` depends on the orientation and the traction
only, not on beta or mu_1: one answer for every rate law. (With p = sigma_n the excess friction
is ``u = (mu_s/mu_1) m`` exactly; with the pressure coupling a monotone function of m, zero
where m is.)

Default ``eps = 1e-6``, the same at every accuracy preset, so that t_jam is one quantity computed
more or less accurately. IDAS's errors in A lie mostly along the orientation path (a timing
error); off the path the margin's error is up to ~2 reltol (measured over beta, shapes and both
pressure readings), so ``eps >= 10 reltol`` is required
(:class:`jamctl.io.settings.SolverSettings`).

Homogeneous flow: every term of Eq. (2) is of degree one in the rate, so the orientation path
A(gamma) after a reversal does not depend on the traction's magnitude. Whether a reversal held at
a constant traction jams is therefore decided exactly in strain space: it jams iff ``gamma_cr``
exists (tau_cr reaches |tau_b| along the path, :meth:`Reversal.gamma_cr`). The margin reaches eps
at ``gamma_eps`` (the first strain with tau_cr = |tau_b|/(1 + eps)) and at the time

    t_eps = int_0^gamma_eps d gamma / gamma_dot(A(gamma), tau_b)

a quadrature in strain (CVODES on ``[A, t](gamma)``, no time integration). Near ``gamma_cr`` the
rate goes as ``m^(1/beta)`` with ``m ~ gamma_cr - gamma``: for beta > 1 the layer stops in finite
time, for beta = 1 exponentially (t_eps ~ ln(1/eps)), for beta < 1 algebraically
(t_eps ~ eps^(1 - 1/beta)), so then t_jam depends strongly on eps (measured: docs, Simulate a
reversal).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import casadi as ca
import numpy as np

from jamctl.discretise.layer import inertia_from_excess
from jamctl.integrators import failing_as, integrator
from jamctl.model import equations as model
from jamctl.model import strain

#: A jammed cell flows again when its margin exceeds eps (1 + UNJAM_SLACK); a located jam is
#: accepted at m <= eps (1 + ACCEPT_SLACK) (the root finder's end of the bracket).
UNJAM_SLACK = 1e-6
ACCEPT_SLACK = 1e-8
CRITERIA = ("margin", "rate")


def stress_margin(tau_abs, tau_cr):
    """Eq. (7) as a margin: ``|tau_b|/tau_cr - 1`` (> 0: the traction can drive flow)."""
    return np.asarray(tau_abs, float) / np.asarray(tau_cr, float) - 1.0


def jam_criterion(solver) -> dict:
    """The criterion in effect, for summaries: ``{kind, tolerance, rule}`` (``solver`` the
    scene's solver settings)."""
    if solver["jam_criterion"] == "rate":
        f = solver["jam_rate_fraction"]
        return {
            "kind": "rate",
            "tolerance": f,
            "rule": f"a cell is jammed when its shear rate is <= {f:g} x the steady rate before "
            "the reversal (practically stopped; not the stress criterion of Eq. 7); it is then "
            "frozen exactly",
        }
    eps = solver["jam_margin"]
    return {
        "kind": "margin",
        "tolerance": eps,
        "rule": f"a cell is jammed when its stress margin |tau_b|/tau_cr(A) - 1 (Eq. 7) is <= "
        f"{eps:g}; it is then frozen exactly and flows again when the margin exceeds {eps:g}; "
        "homogeneous holds are decided in strain space",
    }


def approach(beta: float) -> str:
    """How the rate vanishes at gamma_cr for a rate law ``I = u^(1/beta)``."""
    if beta > 1:
        return f"finite time (beta = {beta:g} > 1: the rate ~ margin^(1/beta) stops at gamma_cr)"
    if beta == 1:
        return "asymptotic, exponential (beta = 1): t_jam grows like ln(1/jam_margin)"
    return (
        f"asymptotic, algebraic (beta = {beta:g} < 1): t_jam grows like "
        f"jam_margin^({1 - 1 / beta:.3g})"
    )


@dataclass(frozen=True)
class HeldReversal:
    """Strain-space answer for a homogeneous reversal held at one traction (module docstring).

    Times are measured from the start of the hold; strains from the state at its start."""

    level: float  #: |tau_b| / tau_cr^s held
    until: float  #: t_hat at which the traction stops being held (the schedule's next change)
    jams: bool  #: gamma_cr exists: the traction falls to tau_cr along the orientation path
    gamma_cr: float | None  #: asymptotic strain (margin 0)
    gamma_at_margin: float | None  #: strain at which the margin reaches jam_margin
    t_at_margin: float | None  #: time after the hold's start at which it does (may be > until)

    def as_dict(self) -> dict:
        return {
            "level": self.level,
            "until": self.until,
            "jams": self.jams,
            "gamma_cr": self.gamma_cr,
            "gamma_at_margin": self.gamma_at_margin,
            "t_at_margin": self.t_at_margin,
        }


def held_reversal(
    a0,
    s: float,
    level: float,
    until: float,
    tau_scale: float,
    eps: float,
    rg: float,
    mu_s: float,
    mu_1: float,
    beta: float,
    H_over_d: float,
    coupling: bool,
    tol: float = strain.DEFAULT_TOL,
    shape=model.DEFAULT_SHAPE,
) -> HeldReversal:
    """Decide in strain space whether holding ``|tau_b| = level tau_scale`` in direction ``s``
    from the planar state ``a0`` jams, and where and when the margin reaches ``eps``."""
    from jamctl.solvers.critical import Reversal  # here: a layered run does not need it

    R = Reversal(rg, mu_s, coupling, s=s, a0=np.asarray(a0, float), tol=tol, shape=shape)
    tau_abs = level * tau_scale
    ratio = tau_abs / R.tau_s
    g_cr = R.gamma_cr(ratio)
    if g_cr is None:
        return HeldReversal(level, until, False, None, None, None)
    g_eps = R.gamma_cr(ratio / (1.0 + eps))
    t_eps = 0.0
    if g_eps > 0:
        F = _time_in_strain(float(beta), tol)
        par = [g_eps, tau_abs, s, rg, mu_s, mu_1, H_over_d, 1.0 if coupling else 0.0, *shape]
        with failing_as(f"jamming: the time to the margin {eps:g} (strain-space quadrature, "
                        f"rg={rg}, beta={beta:g}) failed"):  # fmt: skip
            L = float(np.array(F(x0=np.r_[np.asarray(a0, float), 0.0], p=par)["xf"])[-1, 0])
        t_eps = float(np.expm1(L))
    return HeldReversal(level, until, True, float(g_cr), float(g_eps), t_eps)


@cache
def _time_in_strain(beta: float, tol: float, forward: bool = False) -> ca.Function:
    """CVODES on ``[a, L]`` over scaled strain sigma in [0, 1] (gamma = G sigma), with
    ``L = ln(1 + t)``: ``da/dsigma = G F(a, s)``, ``dL/dsigma = G exp(-L) / gamma_dot(a, tau_b)``;
    parameters ``[G, |tau_b|, s, rg, mu_s, mu_1, H_over_d, coupling, *shape]``.

    The log keeps the step control sane where t grows by many decades near gamma_eps (beta < 1:
    t ~ 1e25 at beta = 0.25); plain ``dt/dgamma`` fails there with CV_TOO_MUCH_WORK (measured),
    and agrees with this form to 2e-9 where both run. Adams with functional iteration, as the
    other strain integrators (non-stiff)."""
    a = ca.SX.sym("a", 3)
    t = ca.SX.sym("t")
    par = ca.SX.sym("par", 8 + model.SHAPE_SIZE)
    G, tau, s, rg, mu_s, mu_1, Hd, cpl = (par[k] for k in range(8))
    shape = par[8:]
    lam, psi, _ = model.shape_functions(rg, shape)
    F = model.orientation_rate_strain(a, s, lam, psi, "planar")
    p = model.flowing_pressure(tau, a, s, rg, cpl, "planar", shape)
    u = model.flowing_excess_friction(tau, p, a, rg, mu_s, mu_1, shape)
    rate = Hd * inertia_from_excess(u, beta) * ca.sqrt(p)
    dae = {"x": ca.vertcat(a, t), "p": par, "ode": G * ca.vertcat(F, ca.exp(-t) / rate)}
    extra = {"ad_weight": 0.0, "ad_weight_sp": 0.0, "fsens_err_con": True} if forward else {}
    return integrator(
        "time_in_strain", "cvodes", dae, 1.0, rtol=tol, atol=tol * 1e-2, max_num_steps=200000,
        linear_multistep_method="adams", nonlinear_solver_iteration="functional", **extra,
    )  # fmt: skip


#: Parameters of the held-jam sensitivities: index in v = [q (strain model), mu_1, H_over_d].
HELD_PARAMETERS = {
    **{
        n: strain.Q_INDEX[n]
        for n in ("rg", "mu_s", "lambda_k", "psi_c", "psi_k", "eta_c", "eta_k", "rate_scale")
    },  # fmt: skip
    "mu_1": strain.Q_SIZE,
    "H_over_d": strain.Q_SIZE + 1,
}


@cache
def _held_time(beta: float, tol: float) -> ca.Function:
    """``(v, guess, G, level) -> (t, dt/dv, dt/dG)``: the time to strain G of a reversal from
    the steady state (rootfinder) held at ``level`` x tau_cr^s, differentiable (CVODES)."""
    fn = strain.strain_functions("planar")
    rf = strain._steady_rootfinder(1e-12)
    n = strain.Q_SIZE + 2
    v = ca.MX.sym("v", n)
    guess = ca.MX.sym("guess", 3)
    G = ca.MX.sym("G")
    level = ca.MX.sym("level")
    q = v[: strain.Q_SIZE]
    a_ss = rf(guess, ca.vertcat(q[0], -1.0, q[3:]))
    tau = level * fn.tau_cr(a_ss, -1.0, q)
    par = ca.vertcat(G, tau, 1.0, q[0], q[1], v[n - 2], v[n - 1], q[2], q[3:])
    L = _time_in_strain(beta, tol, True)(x0=ca.vertcat(a_ss, 0.0), p=par)["xf"][3]
    t = ca.exp(L) - 1.0
    # forward directional derivatives (CVODES forward sensitivities), one per parameter and G:
    # the adjoint (CasADi's choice for a scalar output) fails with CV_TOO_MUCH_WORK on this
    # steep integrand (measured)
    F = ca.Function("held_t", [v, guess, G, level], [t])
    m = n + 1
    fwd = F.forward(m)
    seeds_v = ca.DM(np.hstack([np.eye(n), np.zeros((n, 1))]))
    seeds_G = ca.DM(np.r_[np.zeros(n), 1.0]).T
    d = fwd(v, guess, G, level, t, seeds_v, ca.DM.zeros(3, m), seeds_G, ca.DM.zeros(1, m))
    return ca.Function("held_t_J", [v, guess, G, level], [t, d[:, :n], d[:, n]])


def held_sensitivities(setup, held: HeldReversal) -> dict | None:
    """Exact ``d gamma_at_margin/d theta`` and ``d t_at_margin/d theta`` of a held reversal from
    the steady state (theta: ``HELD_PARAMETERS``): the strain by the implicit-function theorem on
    ``tau_cr(gamma)/tau_cr^s = level/(1 + eps)``, the time by differentiating the strain
    quadrature (CVODES forward sensitivities) along with its moving end. None where undefined
    (no jam, a jam at once, a start that is not the steady state, the full orientation model)."""
    from jamctl.solvers import calibration as cal

    if (held is None or not held.jams or not held.gamma_at_margin or not setup.steady_start
            or setup.reduction != "planar"):  # fmt: skip
        return None
    rg = float(setup.rg[0])
    q = np.asarray(strain._q(rg, setup.mu_s, setup.coupling, setup.shape), float)
    guess = cal._guess(rg, q)
    g = held.gamma_at_margin
    Jq, Jg = (np.array(M) for M in cal._point_jacobian()(q, guess, g))
    n = strain.Q_SIZE + 2
    dg = np.zeros(n)
    dg[: strain.Q_SIZE] = -Jq[0] / Jg.ravel()[0]
    v = np.r_[q, setup.mu_1, setup.H_over_d]
    _, dt_dv, dt_dG = (np.array(M) for M in _held_time(float(setup.beta), strain.DEFAULT_TOL)(
        v, guess, g, held.level))  # fmt: skip
    dt = dt_dv.ravel() + float(np.ravel(dt_dG)[0]) * dg
    names = list(HELD_PARAMETERS)
    idx = [HELD_PARAMETERS[k] for k in names]

    return {
        "gamma_at_margin": dict(zip(names, map(float, dg[idx]))),
        "t_at_margin": dict(zip(names, map(float, dt[idx]))),
        "method": "implicit-function theorem on the strain; the strain quadrature's CVODES "
        "sensitivities for the time",
    }
