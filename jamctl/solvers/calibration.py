"""Weighted least squares of the strain-space model to a user's data (``jamctl calibrate``).

Model: the critical-shear curve ``tau_cr(gamma)/tau_cr^s`` and the shear ordering
``A_p(gamma)/A_p^s`` after a reversal from the steady state (Eqs. 2, 5, 7 in strain space,
:mod:`jamctl.model.strain`), as functions of the free parameters (Eq. 5 constants, factors given
directly, mu_s). Every residual and its Jacobian come from one CasADi graph: the steady state
through CasADi's Newton ``rootfinder`` (derivatives by the implicit-function theorem), the path
through a CVODES integrator on the data's strain grid (with its variational equations for the
free constants). Targets on
extrema use the same graph at the extremum's strain (held fixed: the envelope theorem, since
d tau_cr/d gamma = 0 there); a target on ``gamma_cr`` uses the implicit-function theorem,
``d gamma_cr/d theta = -(d f/d theta)/(d f/d gamma)``.

Solver: bounded Levenberg-Marquardt (a Gauss-Newton method with a trust damping, steps projected
on the bounds), exact first derivatives. Statistics at the optimum from the weighted Jacobian:
covariance ``s^2 (J^T J)^-1`` (s^2 = weighted residual sum / dof, unless the sigmas are taken as
absolute), 95 % intervals with Student's t, correlations, and identifiability from the singular
values of J scaled by the parameter magnitudes: a right singular vector with a singular value
below ``IDENTIFIABILITY_TOL`` x the largest is a combination of parameters the data cannot fix.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cache

import casadi as ca
import numpy as np

from jamctl.errors import InputError, SolverError
from jamctl.integrators import failing_as, integrator
from jamctl.model import equations as model
from jamctl.model import strain
from jamctl.solvers.critical import Reversal

#: Parameters a fit may free, and their index in the strain model's q = [rg, mu_s, coupling,
#: *shape] (lam, psi, eta: the value v; its weight w is set to 1 when freed).
FITTABLE = {
    "mu_1": -2,  # time series only (index into the run vector [mu_1, H_over_d])
    "H_over_d": -1,
    **{
        n: strain.Q_INDEX[n]
        for n in ("mu_s", "lambda_k", "psi_c", "psi_k", "eta_c", "eta_k", "lam", "psi", "eta")
    },  # fmt: skip
}
#: Relative singular value below which a parameter combination is reported unidentifiable.
IDENTIFIABILITY_TOL = 1e-6
TOL = 1e-10  # CVODES / Newton tolerance of the fit's strain-space solves
#: IDAS tolerance of time-series fits (measured: at 1e-10 the same optimum to 1e-7 in cost,
#: 2.5x slower)
RUN_TOL = 1e-8


@dataclass(frozen=True)
class Series:
    """One group of points sharing a shape: strains ``gamma`` (sorted), observed ``y``, weights
    ``1/sigma``; ``what`` is ``tau_cr_ratio`` or ``A_p_ratio``."""

    label: str
    rg: float
    what: str
    gamma: np.ndarray
    y: np.ndarray
    sigma: np.ndarray
    weighted: bool = True  # False: no sigma given, every point weighs 1


@dataclass(frozen=True)
class TimeSeries:
    """Observations of a homogeneous run: a reversal at t_hat = 0 from steady shear at -level to
    +level (held), ``what`` = ``shear_rate`` (d gamma/d t_hat) or ``gamma`` at ``t`` (sorted,
    > 0); ``beta`` is structural (fixed)."""

    label: str
    rg: float
    level: float
    what: str
    t: np.ndarray
    y: np.ndarray
    sigma: np.ndarray
    weighted: bool = True  # False: no sigma given, every point weighs 1


@dataclass(frozen=True)
class Target:
    """A named scalar: ``tau_cr_max_ratio``, ``tau_cr_min_ratio`` or ``gamma_cr`` (at
    ``level``) of shape ``rg``, or a steady-state component ``A_xx``, ``A_yy``, ``A_xy``
    (steady shear in +x), observed ``y`` with tolerance ``sigma``."""

    label: str
    rg: float
    what: str
    y: float
    sigma: float
    level: float | None = None


@dataclass(frozen=True)
class Check:
    """A discrete statement evaluated at the optimum, not fitted (not differentiable):
    ``argmax_rg``, the shape of ``over`` with the largest tau_cr^max."""

    label: str
    what: str
    y: float
    over: tuple


def evaluate_checks(prob: Problem, theta) -> dict:
    """The checks at parameters ``theta``: model value and whether it equals the target."""
    out = {}
    q = prob.q(theta)
    for c in prob.checks:
        vals = {}
        for rg in c.over:
            R = Reversal(float(rg), float(q[1]), bool(q[2]), tol=TOL, shape=tuple(q[3:]))
            vals[float(rg)] = R.extrema(minimum=False)["tau_cr_max_ratio"]
        m = max(vals, key=vals.get)
        out[c.label] = {"target": c.y, "model": m, "over": list(c.over),
                        "tau_cr_max_ratio": vals, "reproduced": bool(m == c.y)}  # fmt: skip
    return out


@dataclass
class Problem:
    """The fit: free names with bounds and starts, the fixed q template, the data."""

    free: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    start: np.ndarray
    q0: np.ndarray  # strain-model parameter template (rg entry is set per series)
    series: list[Series] = field(default_factory=list)
    targets: list[Target] = field(default_factory=list)
    absolute_sigma: bool = False
    runs: list[TimeSeries] = field(default_factory=list)
    run0: np.ndarray = field(default_factory=lambda: np.array([45.2, 10.0]))  # mu_1, H_over_d
    beta: float = 1.0
    checks: list[Check] = field(default_factory=list)

    def q(self, theta) -> np.ndarray:
        """The strain-model q (without rg) at free values ``theta``."""
        q = self.q0.copy()
        for name, val in zip(self.free, theta):
            if FITTABLE[name] < 0:
                continue
            q[FITTABLE[name]] = val
            if name in ("lam", "psi", "eta"):
                q[FITTABLE[name] - 1] = 1.0
        return q

    def run_parameters(self, theta) -> np.ndarray:
        """``[mu_1, H_over_d]`` at free values ``theta``."""
        v = self.run0.copy()
        for name, val in zip(self.free, theta):
            if FITTABLE[name] < 0:
                v[FITTABLE[name]] = val
        return v

    @property
    def n_points(self) -> int:
        return (sum(len(s.y) for s in self.series) + len(self.targets)
                + sum(len(s.y) for s in self.runs))  # fmt: skip


# --------------------------------------------------------------------------------------------
# the model graph
# --------------------------------------------------------------------------------------------
@cache
def _path_function(gammas: tuple) -> ca.Function:
    """``(q, a_guess) -> [tau_cr/tau_cr^s, A_p/A_p^s]`` at the strains ``gammas`` (sorted,
    > 0) after a reversal from the steady state in -x, differentiable in q."""
    fn = strain.strain_functions("planar")
    rf = strain._steady_rootfinder(min(TOL, 1e-12))
    q = ca.MX.sym("q", strain.Q_SIZE)
    guess = ca.MX.sym("guess", 3)
    a_ss = rf(guess, ca.vertcat(q[0], -1.0, q[3:]))
    tau_s = fn.tau_cr(a_ss, -1.0, q)
    g = np.asarray(gammas, float)
    G = float(g[-1])
    a = ca.MX.sym("a", 3)
    par = ca.MX.sym("par", 1 + strain.Q_SIZE)  # [s, q]
    dae = {"x": a, "p": par, "ode": G * fn.rate(a, par[0], par[1:])}
    # Adams (the strain path is not stiff): measured on 64 extreme shapes (r_g to +-0.95,
    # lambda_k 1-20, psi_c 0.1-2, eta_c 0.1-0.9) 0.5 s against BDF's 1.0 s with the Jacobian,
    # never slower than 0.7 of BDF, values equal to 3e-9 and as close to rtol 1e-13 as BDF's
    F = integrator("fit_path", "cvodes", dae, list(g / G), rtol=TOL, atol=TOL * 1e-2,
                   max_num_steps=200000, linear_multistep_method="adams")  # fmt: skip
    X = F(x0=a_ss, p=ca.vertcat(1.0, q))["xf"]
    n = len(g)
    tau = fn.tau_cr.map(n)(X, 1.0, ca.repmat(q, 1, n)) / tau_s
    ap = (X[0, :] + X[1, :]) / (a_ss[0] + a_ss[1])
    return ca.Function("fit_path", [q, guess], [ca.vertcat(tau, ap)])


@cache
def _point_function() -> ca.Function:
    """``(q, a_guess, gamma) -> [tau_cr/tau_cr^s, d/d gamma of it]`` at one strain gamma > 0,
    differentiable in q and gamma (targets on extrema and gamma_cr)."""
    fn = strain.strain_functions("planar")
    rf = strain._steady_rootfinder(min(TOL, 1e-12))
    step, _ = strain._integrators("planar", TOL, 1)
    q = ca.MX.sym("q", strain.Q_SIZE)
    guess = ca.MX.sym("guess", 3)
    gam = ca.MX.sym("gamma")
    a_ss = rf(guess, ca.vertcat(q[0], -1.0, q[3:]))
    tau_s = fn.tau_cr(a_ss, -1.0, q)
    a = step(x0=a_ss, p=ca.vertcat(gam, 1.0, q))["xf"]
    d = fn.derivs(a, 1.0, q)
    return ca.Function("fit_point", [q, guess, gam], [ca.vertcat(d[0], d[1]) / tau_s])


def _guess(rg: float, q: np.ndarray) -> np.ndarray:
    """Newton start for the steady state: the continuation solve at these parameters."""
    return strain.steady_state(rg, -1.0, tol=1e-12, shape=q[3:])


def residuals(prob: Problem, theta) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """Weighted residuals ``(model - data)/sigma``, their Jacobian in theta (exact), and the
    model values per series and target (unweighted)."""
    q_base = prob.q(theta)
    idx = [FITTABLE[n] for n in prob.free]
    # strain-space data do not depend on mu_1, H_over_d: zero columns for them
    sel = [k for k, i in enumerate(idx) if i >= 0]
    qidx = tuple(idx[k] for k in sel)
    r, J, vals = [], [], []

    def full(Jq):
        out = np.zeros((Jq.shape[0], len(idx)))
        out[:, sel] = Jq
        return out

    for s, (m, Jm) in zip(prob.series, _series_values(prob.series, q_base, qidx)):
        vals.append(m)
        r.append((m - s.y) / s.sigma)
        J.append(full(Jm) / s.sigma[:, None])
    for t in prob.targets:
        q = q_base.copy()
        q[0] = t.rg
        v, jac = _target(t, q)
        vals.append(np.array([v]))
        r.append(np.array([(v - t.y) / t.sigma]))
        J.append(full(jac[list(qidx)][None, :]) / t.sigma)
    for ts in prob.runs:
        q = q_base.copy()
        q[0] = ts.rg
        v = np.r_[q, prob.run_parameters(theta)]  # [q, mu_1, H_over_d]
        vidx = tuple(i if i >= 0 else len(v) + i for i in idx)
        fn = _run_with_jacobian(tuple(ts.t), ts.level, ts.what, prob.beta, vidx)
        # e.g. a level so high that IDAS cannot follow the layer
        with failing_as(f"time series {ts.label}: IDAS could not integrate the run at level "
                        f"{ts.level:g} (rg={ts.rg:g})"):  # fmt: skip
            m, Jm = (np.array(M) for M in fn(v, _guess(ts.rg, q)))
        m = m.ravel()
        vals.append(m)
        r.append((m - ts.y) / ts.sigma)
        J.append(Jm / ts.sigma[:, None])
    return np.concatenate(r), np.vstack(J), vals


def _series_values(series, q_base: np.ndarray, qidx: tuple) -> list:
    """``[(model values, d values / d q[qidx])]`` of every curve: the curves that share their
    strains and quantity in one call of the mapped path function, on every core (threads:
    measured 1.65x on 2 cores for 8 curves, the values identical to one call per curve)."""
    out: list = [None] * len(series)
    groups: dict = {}
    for k, s in enumerate(series):
        groups.setdefault((tuple(s.gamma), 0 if s.what == "tau_cr_ratio" else 1), []).append(k)
    for (gammas, row), ks in groups.items():
        qs = []
        for k in ks:
            q = q_base.copy()
            q[0] = series[k].rg
            qs.append(q)
        guesses = [_guess(series[k].rg, q) for k, q in zip(ks, qs)]
        if not qidx:
            P = _path_function(gammas)
            for k, q, g in zip(ks, qs, guesses):
                out[k] = (np.array(P(q, g))[row].ravel(), np.zeros((len(gammas), 0)))
            continue
        m, Jm = (np.array(M) for M in _mapped_with_jacobian(gammas, row, qidx, len(ks))(
            np.array(qs).T, np.array(guesses).T))  # fmt: skip
        n = len(qidx)
        for j, k in enumerate(ks):
            out[k] = (m[:, j], Jm[:, j * n : (j + 1) * n])
    return out


@cache
def _mapped_with_jacobian(gammas: tuple, row: int, idx: tuple, n: int) -> ca.Function:
    """:func:`_with_jacobian` over ``n`` curves (columns of q and guess), in threads."""
    from jamctl.solvers.sweep import cores

    F = _with_jacobian(gammas, row, idx)
    return F if n == 1 else F.map(n, "thread", min(n, cores()))


@cache
def _run_function(times: tuple, level: float, what: str, beta: float) -> ca.Function:
    """``(v = [q, mu_1, H_over_d], guess) -> observations`` of a held reversal at ``level`` in
    homogeneous flow: the one-cell layer DAE (:mod:`jamctl.discretise.layer`) by IDAS on the
    output grid ``times``, from the steady state (CasADi rootfinder) with a consistent
    algebraic start (closed form), differentiable in v (IDAS forward sensitivities)."""
    from jamctl.discretise import layer as dae

    fn = strain.strain_functions("planar")
    rf = strain._steady_rootfinder(min(TOL, 1e-12))
    L = dae.layer_dae(1, "planar", float(beta))
    v = ca.MX.sym("v", strain.Q_SIZE + 2)
    guess = ca.MX.sym("guess", 3)
    q, mu_1, Hd = v[: strain.Q_SIZE], v[strain.Q_SIZE], v[strain.Q_SIZE + 1]
    rg, mu_s, cpl, shape = q[0], q[1], q[2], q[3:]
    a_ss = rf(guess, ca.vertcat(rg, -1.0, shape))
    tau = level * fn.tau_cr(a_ss, -1.0, q)
    lam, psi, eta = model.shape_functions(rg, shape)
    T = float(times[-1])
    P = ca.vertcat(T, tau, tau, 1.0, 1.0, lam, psi, eta, mu_s, mu_1, Hd, 0.0, cpl)
    p0 = model.flowing_pressure(tau, a_ss, 1.0, rg, cpl, "planar", shape)
    u0 = model.flowing_excess_friction(tau, p0, a_ss, rg, mu_s, mu_1, shape)
    F = integrator("fit_run", "idas", L.dae, list(np.asarray(times) / T), rtol=RUN_TOL,
                   atol=RUN_TOL * 1e-2, max_num_steps=200000, calc_ic=False,
                   quad_err_con=True)  # fmt: skip
    out = F(x0=a_ss, z0=ca.vertcat(p0, u0), p=P)
    if what == "gamma":
        obs = out["qf"].T
    else:
        n = len(times)
        Z = out["zf"]
        obs = ca.vertcat(*[Hd * dae.inertia_from_excess(Z[1, k], beta) * ca.sqrt(Z[0, k])
                           for k in range(n)])  # fmt: skip
    return ca.Function("fit_run", [v, guess], [obs])


def _free_jacobian(F: ca.Function, idx: tuple, row: int | None = None) -> ca.Function:
    """``(v, guess) -> (values, d values / d v[idx])`` of ``F(v, guess)`` (one output row of a
    path function, if ``row`` is given): sensitivities only in the free entries ``idx`` (3
    instead of all 15 entries of q: ~4x less CVODES work)."""
    n = F.size1_in(0)
    vfull = ca.MX.sym("v", n)
    th = ca.MX.sym("theta", len(idx))
    v = ca.vertcat(*[th[idx.index(i)] if i in idx else vfull[i] for i in range(n)])
    g = ca.MX.sym("g", 3)
    out = F(v, g) if row is None else F(v, g)[row, :].T
    f = ca.Function("vj", [vfull, th, g], [out, ca.jacobian(out, th)])
    return ca.Function("vJ", [vfull, g], f(vfull, vfull[list(idx)], g))


@cache
def _run_with_jacobian(times: tuple, level: float, what: str, beta: float, idx: tuple):
    """``(v, guess) -> (observations, d/d v[idx])`` of :func:`_run_function`."""
    return _free_jacobian(_run_function(times, level, what, beta), idx)


@cache
def _with_jacobian(gammas: tuple, row: int, idx: tuple) -> ca.Function:
    """``(q, guess) -> (values, d values / d q[idx])`` of one output row of
    :func:`_path_function` (0: tau_cr/tau_cr^s, 1: A_p/A_p^s), the same path with its
    variational equations written out: ``dS/dgamma = (dF/dA) S + dF/dq[idx]`` for
    ``S = dA/dq[idx]``, from ``S(0) = d A_ss/d q[idx]`` (the rootfinder's implicit-function
    theorem), integrated with the state in one CVODES Adams run (functional iteration; the
    sensitivities error-controlled too). Measured on 3 shapes x 149 strains, 2 free constants:
    2.1 ms a curve, the Jacobian within 1.6e-9 of a rtol 1e-13 reference; CasADi's own
    sensitivities of the integrator took 11.5 ms (within 1.2e-9), values equal to 2e-10."""
    fn = strain.strain_functions("planar")
    rf = strain._steady_rootfinder(min(TOL, 1e-12))
    k, nq = len(idx), strain.Q_SIZE
    q = ca.MX.sym("q", nq)
    guess = ca.MX.sym("guess", 3)
    th = ca.MX.sym("theta", k)
    qt = ca.vertcat(*[th[idx.index(i)] if i in idx else q[i] for i in range(nq)])
    a_ss = rf(guess, ca.vertcat(qt[0], -1.0, qt[3:]))
    tau_s = fn.tau_cr(a_ss, -1.0, qt)
    g = np.asarray(gammas, float)
    G = float(g[-1])
    a, S, p = ca.SX.sym("a", 3), ca.SX.sym("S", 3, k), ca.SX.sym("p", nq)
    f = G * fn.rate(a, 1.0, p)
    fS = ca.jacobian(f, a) @ S + ca.jacobian(f, p)[:, list(idx)]
    dae = {"x": ca.vertcat(a, ca.vec(S)), "p": p, "ode": ca.vertcat(f, ca.vec(fS))}
    F = integrator("fit_path_sens", "cvodes", dae, list(g / G),
                   **strain._adams_options(TOL))  # fmt: skip
    X = F(x0=ca.vertcat(a_ss, ca.vec(ca.jacobian(a_ss, th))), p=qt)["xf"]
    n = len(g)
    if row == 0:  # tau_cr(A, q) at every strain, and its total derivative in theta
        tq = fn.tau_cr(a, 1.0, p)
        dt = ca.jacobian(tq, a) @ S + ca.jacobian(tq, p)[:, list(idx)]
        V = ca.Function("tau_S", [a, ca.vec(S), p], [tq, dt]).map(n)
        val, dval = V(X[:3, :], X[3:, :], ca.repmat(qt, 1, n))
        den = tau_s
    else:  # A_p = A_xx + A_yy
        val, dval = X[0, :] + X[1, :], X[3::3, :] + X[4::3, :]
        den = a_ss[0] + a_ss[1]
    dval = ca.reshape(dval, k, n).T if row == 0 else dval.T
    ratio = val.T / den
    J = (dval - ratio @ ca.jacobian(den, th)) / den
    out = ca.Function("path_J", [q, th, guess], [ratio, J])
    return ca.Function("vJ", [q, guess], out(q, q[list(idx)], guess))


@cache
def _point_jacobian() -> ca.Function:
    P = _point_function()
    q = ca.MX.sym("q", strain.Q_SIZE)
    g = ca.MX.sym("g", 3)
    gam = ca.MX.sym("gamma")
    out = P(q, g, gam)
    return ca.Function("Jp", [q, g, gam], [ca.jacobian(out, q), ca.jacobian(out, gam)])


STEADY = ("A_xx", "A_yy", "A_xy")


@cache
def _steady_with_jacobian() -> ca.Function:
    """``(q, guess) -> (a_ss, d a_ss / d q)`` of the steady state in +x (rootfinder: IFT)."""
    rf = strain._steady_rootfinder(min(TOL, 1e-12))
    q = ca.MX.sym("q", strain.Q_SIZE)
    g = ca.MX.sym("g", 3)
    a = rf(g, ca.vertcat(q[0], 1.0, q[3:]))
    return ca.Function("steady_J", [q, g], [a, ca.jacobian(a, q)])


def _target(t: Target, q: np.ndarray) -> tuple[float, np.ndarray]:
    """Value and d value / d q of a target (envelope theorem / implicit-function theorem)."""
    if t.what in STEADY:
        guess = strain.steady_state(t.rg, 1.0, tol=1e-12, shape=q[3:])
        a, Ja = (np.array(M) for M in _steady_with_jacobian()(q, guess))
        k = STEADY.index(t.what)
        return float(a.ravel()[k]), Ja[k]
    R = Reversal(t.rg, float(q[1]), bool(q[2]), tol=TOL, shape=tuple(q[3:]))
    if t.what == "gamma_cr":
        g = R.gamma_cr(t.level)
        if g is None or g == 0.0:
            raise SolverError(
                f"calibrate: target gamma_cr.{t.level:g} at rg={t.rg:g}: the level is "
                + ("never reached" if g is None else "reached at once")
                + " at these parameters (no derivative)"
            )
    else:
        ex = R.extrema()
        g = ex["gamma_at_max"] if t.what == "tau_cr_max_ratio" else ex["gamma_at_min"]
        if g == 0.0:
            raise SolverError(
                f"calibrate: target {t.what} at rg={t.rg:g}: the maximum is at the reversal "
                "(gamma = 0) at these parameters"
            )
    guess = _guess(t.rg, q)
    f = np.array(_point_function()(q, guess, g)).ravel()
    Jq, Jg = (np.array(M) for M in _point_jacobian()(q, guess, g))
    if t.what == "gamma_cr":
        return float(g), -Jq[0] / f[1]  # d gamma_cr/dq = -(df/dq)/(df/dgamma)
    return float(f[0]), Jq[0]  # df/dgamma = 0 at the extremum: the envelope theorem


# --------------------------------------------------------------------------------------------
# the solver and the statistics
# --------------------------------------------------------------------------------------------
@dataclass
class Fit:
    theta: np.ndarray
    cost: float  # 0.5 sum of weighted squared residuals
    status: str
    iterations: int
    r: np.ndarray
    J: np.ndarray


def _gauss_newton_decrease(A: np.ndarray, g: np.ndarray) -> float:
    """The cost decrease ``g^T A^-1 g / 2`` the Gauss-Newton model predicts for its full step
    (``A = J^T J``, ``g = J^T r``; a least-squares solve where A is singular)."""
    step = np.linalg.lstsq(A, g, rcond=None)[0]
    return 0.5 * float(g @ step)


def levenberg_marquardt(prob: Problem, start, max_iter: int = 100) -> Fit:
    """Bounded Levenberg-Marquardt from ``start`` (steps projected on the bounds). A Jacobian
    with a non-finite entry, or a linear solve that fails on it, is a :class:`SolverError`."""
    try:
        return _levenberg_marquardt(prob, start, max_iter)
    except np.linalg.LinAlgError as err:  # e.g. an SVD of a Jacobian at 1e-300 scales
        raise SolverError(f"calibrate: the Gauss-Newton step failed ({err}) at "
                          f"{_at(prob, start)}; allowed: bounds on the parameters' own scale"
                          ) from None  # fmt: skip


def _at(prob: Problem, theta) -> str:
    return ", ".join(f"{n} = {x:.4g}" for n, x in zip(prob.free, np.ravel(theta)))


def _levenberg_marquardt(prob: Problem, start, max_iter: int) -> Fit:
    lo, hi = prob.lower, prob.upper
    th = np.clip(np.asarray(start, float), lo, hi)
    r, J, _ = residuals(prob, th)
    with np.errstate(over="ignore"):
        cost, mu = 0.5 * r @ r, 1e-3
    if not np.isfinite(cost):
        k = int(np.argmax(np.where(np.isfinite(r), np.abs(r), np.inf)))
        raise InputError(
            f"data: the weighted residuals (model - data)/sigma overflow (|r| = {abs(r[k]):.3g} "
            f"at point {k + 1} of {r.size}); allowed: data values and tolerances on the scale "
            "of the model's ratios (of order one)"
        )
    for it in range(1, max_iter + 1):
        with np.errstate(over="ignore", invalid="ignore"):
            g = J.T @ r
            A = J.T @ J
        if not (np.isfinite(A).all() and np.isfinite(g).all()):  # LAPACK would print, then fail
            raise SolverError(
                f"calibrate: the residuals' Jacobian is not finite (or J^T J overflows) at "
                f"{_at(prob, th)}; allowed: bounds on the parameters' own scale"
            )
        d = np.diag(A).copy()
        d[d <= 0] = 1.0
        # projected gradient small: converged (a bound-active parameter has g pushing outward)
        free = ~(((th <= lo) & (g > 0)) | ((th >= hi) & (g < 0)))
        if np.linalg.norm(g[free]) <= 1e-12 * max(1.0, 2 * cost) and it > 1:
            return Fit(th, cost, "converged (gradient)", it, r, J)
        # the full Gauss-Newton step would lower the cost by less than 1e-12 of it (SciPy's
        # ftol, at the setting the peers use): below the cost's rounding from the integration
        gn = _gauss_newton_decrease(A[np.ix_(free, free)], g[free]) if free.any() else 0.0
        if it > 1 and gn <= 1e-12 * cost:
            return Fit(th, cost, "converged (predicted decrease below 1e-12 of the cost)", it,
                       r, J)  # fmt: skip
        while True:
            step = np.zeros_like(th)
            if free.any():
                Af = A[np.ix_(free, free)] + mu * np.diag(d[free])
                step[free] = np.linalg.solve(Af, -g[free])
            new = np.clip(th + step, lo, hi)
            try:
                r_n, J_n, _ = residuals(prob, new)
                c_n = 0.5 * r_n @ r_n
            except SolverError:
                c_n = np.inf
            if c_n < cost:
                small = np.all(np.abs(new - th) <= 1e-10 * (np.abs(th) + 1e-8))
                rel = (cost - c_n) / max(cost, 1e-300)
                th, r, J, cost = new, r_n, J_n, c_n
                mu = max(mu / 3, 1e-12)
                if small or rel < 1e-14:
                    return Fit(th, cost, "converged (step)", it, r, J)
                break
            mu *= 4
            if mu > 1e12:  # no step decreases the cost: a minimum to the residuals' precision
                gn = float(np.linalg.norm(g[free]))
                return Fit(th, cost, f"converged (no further descent; |projected gradient| "
                           f"{gn:.1e}, cost {cost:.6g})", it, r, J)  # fmt: skip
    return Fit(th, cost, "max_iter", max_iter, r, J)


#: p-value of the chi-square test below which the data are said to contradict the model.
LACK_OF_FIT_P = 1e-3
#: Tolerances beyond which a missed target is a lack of fit, whatever the weighting: a target's
#: tolerance is the user's absolute statement of how well the model must reproduce it.
TARGET_MISS = 3.0


def _targets_outside_tolerance(prob: Problem, r: np.ndarray) -> list[dict]:
    """The targets whose fitted value lies outside ``value ± tolerance`` (weighted residual
    beyond 1), from the weighted residuals ``r`` (curves first, then targets)."""
    k0 = sum(len(s.y) for s in prob.series)
    out = []
    for t, w in zip(prob.targets, r[k0 : k0 + len(prob.targets)]):
        if abs(w) > 1.0:
            out.append({"label": t.label, "data": t.y, "model": float(t.y + w * t.sigma),
                        "tolerance": t.sigma, "tolerances_off": float(w)})  # fmt: skip
    return out


def statistics(prob: Problem, fit: Fit) -> dict:
    """Standard errors, 95 % intervals, correlations, identifiability and the goodness of fit
    at the optimum.

    The covariance is ``s^2 (J^T J)^+`` on the identifiable subspace (a pseudo-inverse through
    the SVD of J scaled by the parameter values): only the parameters that take part in an
    unidentifiable direction lose their intervals. With ``absolute_sigma`` the weighted sum of
    squares is a chi-square of ``dof`` degrees of freedom under the model: its p-value tests the
    fit (``status`` says when the data contradict the model); else ``s^2`` comes from the
    residuals and only the reduced chi-square is reported.
    """
    from jamctl.solvers.distributions import chi2_survival, t_quantile

    J, r, th = fit.J, fit.r, fit.theta
    if not np.isfinite(J).all():  # the SVD below would fail, after LAPACK printed
        raise SolverError(
            f"calibrate: the residuals' Jacobian is not finite at the optimum "
            f"{_at(prob, th)}; allowed: bounds on the parameters' own scale"
        )
    m, n = J.shape
    dof = m - n
    chi2 = float(r @ r)
    s2 = 1.0 if prob.absolute_sigma else (chi2 / dof if dof > 0 else np.nan)
    scale = np.where(np.abs(th) > 0, np.abs(th), 1.0)
    U, sv, Vt = np.linalg.svd(J * scale, full_matrices=False)
    rel = sv / sv[0] if sv[0] > 0 else np.zeros_like(sv)
    weak = [k for k in range(n) if rel[k] < IDENTIFIABILITY_TOL]
    strong = [k for k in range(n) if k not in weak]
    combos = []
    for k in weak:
        v = Vt[k] / np.max(np.abs(Vt[k]))
        combos.append(
            {
                "relative_singular_value": float(rel[k]),
                "direction": {name: float(c) for name, c in zip(prob.free, v) if abs(c) > 1e-3},
            }
        )
    involved = {name for c in combos for name in c["direction"]}
    cov = None
    if dof > 0 and strong:
        Vs = Vt[strong].T / sv[strong]
        cov = s2 * (scale[:, None] * (Vs @ Vs.T) * scale[None, :])
    tq = t_quantile(dof, 0.975) if dof > 0 else np.nan
    params, flags = {}, []
    for i, name in enumerate(prob.free):
        se = None if cov is None or name in involved else float(np.sqrt(cov[i, i]))
        ci = None if se is None else [float(th[i] - tq * se), float(th[i] + tq * se)]
        outside = ci is not None and (ci[0] < prob.lower[i] or ci[1] > prob.upper[i])
        if outside:
            flags.append(f"the 95 % interval of {name} leaves its bounds "
                         f"[{prob.lower[i]:g}, {prob.upper[i]:g}]")  # fmt: skip
        at = th[i] <= prob.lower[i] or th[i] >= prob.upper[i]
        if at and se is not None:
            flags.append(f"{name} = {th[i]:g} is at its bound: its interval is that of an "
                         "optimum inside the bounds, and the data may want it beyond")  # fmt: skip
        params[name] = {
            "value": float(th[i]),
            "stderr": se,
            "ci95": ci,
            "ci95_outside_bounds": bool(outside),
            "start": None,
            "bound_active": bool(at),
        }
    corr = None
    if cov is not None:
        keep = [i for i, name in enumerate(prob.free) if name not in involved]
        d = np.sqrt(np.diag(cov))
        corr = [[float(cov[i, j] / (d[i] * d[j])) if i in keep and j in keep else None
                 for j in range(n)] for i in range(n)]  # fmt: skip
    p_value = chi2_survival(dof, chi2) if prob.absolute_sigma and dof > 0 else None
    missed = _targets_outside_tolerance(prob, r)
    flags += [f"target {m['label']}: model {m['model']:.4g} outside {m['data']:g} ± "
              f"{m['tolerance']:g} ({m['tolerances_off']:.2f} tolerances)"
              for m in missed]  # fmt: skip
    far = [m for m in missed if abs(m["tolerances_off"]) > TARGET_MISS]
    if far:
        m = far[0]
        status = (f"lack of fit: target {m['label']} is not reached within its tolerance "
                  f"(model {m['model']:.4g}, data {m['data']:g} ± {m['tolerance']:g}, "
                  f"{m['tolerances_off']:.1f} tolerances)"
                  + (f" and {len(far) - 1} more" if len(far) > 1 else ""))  # fmt: skip
    elif dof <= 0:  # the fit need not pass through the data: a bound may hold it off
        status = (f"no degrees of freedom ({m} data point{'s' if m != 1 else ''} for {n} "
                  f"free parameter{'s' if n != 1 else ''}): no intervals")  # fmt: skip
        held = [name for name, p in params.items() if p["bound_active"]]
        if held:
            status += (f"; at a bound: {', '.join(held)}, the largest weighted residual "
                       f"{np.max(np.abs(r)):.3g}")  # fmt: skip
    elif p_value is not None and p_value < LACK_OF_FIT_P:
        status = (f"lack of fit: the data contradict the model (chi^2 = {chi2:.4g} on {dof} "
                  f"dof, p = {p_value:.2g})")  # fmt: skip
    elif combos:
        status = "unidentifiable: " + ", ".join(sorted(involved)) + " have no intervals"
    else:
        status = "ok"
    if 0 < dof < 3:
        flags.append(f"only {dof} degree(s) of freedom: the intervals rest on few residuals")
    return {
        "parameters": params,
        "status": status,
        "notes": flags,
        "cost": float(fit.cost),
        "residual_rms": float(np.sqrt(np.mean(r**2))),
        "chi2": chi2,
        "reduced_chi2": chi2 / dof if dof > 0 else None,
        "p_value": p_value,
        "targets_outside_tolerance": missed,
        "dof": int(dof),
        "sigma_scale": "absolute" if prob.absolute_sigma else "estimated from the residuals",
        "residual_variance": float(s2) if np.isfinite(s2) else None,
        "correlation": corr,
        "identifiability": {
            "singular_values": [float(v) for v in sv],
            "relative_singular_values": [float(v) for v in rel],
            "scaled_by": "the parameter values (J diag |theta|)",
            "unidentifiable": combos,
        },
    }
