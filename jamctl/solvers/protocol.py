"""Traction protocol design: optimal control of tau_b(t) that reverses a flow without jamming.

The homogeneous layer DAE (``dae.cell_equations``: Eqs. 2, 6 and sigma_yy = -sigma_n, p and u
algebraic) is transcribed with CasADi Opti and solved by IPOPT, either by direct collocation
(Radau, the DAE residuals imposed at the collocation points) or by direct multiple shooting
(CVODES on each control interval, the algebraic variables replaced by their exact closed form).
The traction is piecewise linear on K intervals (the schedule format of
:mod:`jamctl.io.schedule`), in the fixed direction ``s`` of the protocol.

Problem (levels are |tau_b|/tau_cr^s, time t_hat):

    minimise   J in {work = int tau_b gamma_dot dt, T, max tau_b, int tau_b^2 dt}
               + w_smooth sum_k (level_{k+1} - level_k)^2
    subject to the layer DAE from the start state (steady shear in -s, or a jammed state),
               level_min <= level_k <= level_max, |level_{k+1} - level_k| <= rate_max h,
               |tau_b| >= (1 + m) tau_cr(A)   (jamming margin, Eq. 7),
               gamma(T) >= gamma_goal (the reversal completed), T fixed or free.

Because Eq. (2) is rate independent, the orientation path A(gamma) does not depend on the
protocol: the jamming threshold along it and the fastest possible reversal are known before the
solve (strain space), which makes infeasibility explainable in one line. Every designed schedule
is verified by an independent forward simulation (:class:`jamctl.simulate.Simulator`, tight
tolerance, margin checked between the control points).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from jamctl import interrupt
from jamctl.discretise import layer as dae
from jamctl.discretise.setup import Setup
from jamctl.errors import SolverError
from jamctl.io import validate as v
from jamctl.io.progress import log
from jamctl.io.scene import Scene, SceneError, merge_table
from jamctl.io.schedule import Schedule
from jamctl.model import equations as model
from jamctl.model import strain
from jamctl.solvers.critical import Reversal
from jamctl.solvers.simulate import Simulator

OBJECTIVES = ("work", "time", "peak", "effort")
METHODS = ("collocation", "multiple-shooting")
DEFAULTS = {
    "start": "steady",
    "start_level": 1.1,
    "direction": None,
    "goal_strain": 5.0,
    "goal_orientation_tol": None,
    "final_time": 600.0,
    "T_max": 5000.0,
    "level_min": 1.0,
    "level_max": 1.6,
    "rate_max": 0.01,
    "margin": 0.02,
    "objective": "work",
    "smoothness": 0.0,
    "intervals": 40,
    "method": "collocation",
    "degree": 3,
    "verify_slack": 1e-3,
    "level_start": None,
    "start_run": None,
    "start_case": None,
}


class Infeasible(SceneError):
    """The protocol problem has no solution; the message says why in one line."""


@dataclass
class Problem:
    """Numeric protocol problem (built from a scene by :func:`problem_from_scene`)."""

    rg: float
    mu_s: float
    mu_1: float
    beta: float
    H_over_d: float
    coupling: bool
    a0: np.ndarray  # start orientation (planar vector)
    s: float  # protocol traction direction
    tau_s: float  # tau_cr^s (sigma_n units): levels multiply it
    omega_ref: float  # steady rate at the reference level (jamming criterion)
    start_jammed: bool
    start_level: float
    gamma_goal: float
    T: float | None  # None: free final time
    T_max: float
    level_min: float
    level_max: float
    rate_max: float
    margin: float
    objective: str
    smoothness: float
    K: int
    method: str
    degree: int
    verify_slack: float
    level_start: float | None = None  # the actuator's level at t = 0+ (None: free)
    jam_rate_fraction: float = 1e-3


# --------------------------------------------------------------------------------------------
# problem set-up and the facts known before the solve (strain space)
# --------------------------------------------------------------------------------------------
def problem_from_scene(scene: Scene, method: str | None = None) -> Problem:
    spec = merge_table(scene.path, "protocol", scene.protocol, DEFAULTS)
    if method:
        spec["method"] = method
    key = lambda k: f"{scene.path}: protocol.{k}"
    where = str(scene.path)
    v.choice("protocol.start", spec["start"], ("steady", "jammed", "run"), where)
    v.choice("protocol.objective", spec["objective"], OBJECTIVES, where)
    v.choice("protocol.method", spec["method"], METHODS, where)
    for k in ("goal_strain", "T_max", "level_max", "rate_max", "start_level"):
        v.number(f"protocol.{k}", spec[k], v.POSITIVE, where)
    for k in ("margin", "smoothness", "level_min", "verify_slack"):
        v.number(f"protocol.{k}", spec[k], v.NON_NEGATIVE, where)
    if spec["goal_orientation_tol"] is not None:
        v.number("protocol.goal_orientation_tol", spec["goal_orientation_tol"], v.POSITIVE, where)
    v.number("protocol.intervals", spec["intervals"], v.Range(4, 400, integer=True), where)
    v.number("protocol.degree", spec["degree"], v.Range(1, 9, integer=True), where)
    T = spec["final_time"]
    if T == "free":
        T = None
    elif isinstance(T, str):
        raise SceneError(
            f'{key("final_time")}: {T!r} is not allowed; allowed: a finite number > 0 or "free"'
        )
    else:
        v.number("protocol.final_time", T, v.POSITIVE, where)
    if spec["objective"] == "time" and T is not None:
        raise SceneError(f"{key('objective')}: 'time' needs final_time = \"free\"")
    ls = spec["level_start"]
    if ls is not None:
        v.number("protocol.level_start", ls, v.Range(spec["level_min"], spec["level_max"]), where)
    if spec["level_min"] >= spec["level_max"]:
        raise SceneError(f"{key('level_min')}: must be below protocol.level_max")
    P = scene.parameters
    rg, mu_s, coupling = P["rg"], P["mu_s"], P["normal_stress_coupling"]
    a_pre = strain.steady_state(rg, -1.0)
    tau_s = strain.critical_shear(a_pre, -1.0, rg, mu_s, coupling)
    if spec["start"] == "steady":
        a0, s, jammed = a_pre, 1.0, False
    elif spec["start"] == "run":
        a0, s, jammed = _state_from_run(scene, spec, key), -1.0, True
    else:
        # the state a reversal at start_level jammed in (gamma_cr, strain space); the protocol
        # then reverses again (direction -1), as the Letter's second reversal
        R = Reversal(rg, mu_s, coupling)
        g = R.gamma_cr(spec["start_level"])
        if g is None:
            raise SceneError(
                f"{key('start_level')}: {spec['start_level']} does not jam "
                f"(tau_cr^max/tau_cr^s = {R.extrema(minimum=False)['tau_cr_max_ratio']:.4f})"
            )
        a0, s, jammed = R.state(g), -1.0, True
    if spec["direction"] is not None:
        if spec["direction"] not in (1, -1):
            raise SceneError(f"{key('direction')}: allowed: 1, -1")
        s = float(spec["direction"])
    ref_level = spec["start_level"] if jammed else 1.0 + spec["margin"] + 0.1
    omega_ref = dae.closed_form_cell(
        a_pre,
        ref_level * tau_s,
        -1.0,
        rg,
        mu_s,
        P["mu_1"],
        P["beta"],
        P["H_over_d"],
        coupling,
        "planar",
    )[2]
    return Problem(
        rg=rg,
        mu_s=mu_s,
        mu_1=P["mu_1"],
        beta=P["beta"],
        H_over_d=P["H_over_d"],
        coupling=coupling,
        a0=np.asarray(a0, float),
        s=s,
        tau_s=tau_s,
        omega_ref=omega_ref,
        start_jammed=jammed,
        start_level=spec["start_level"],
        gamma_goal=_goal_strain(spec, rg, mu_s, coupling, a0, s, key),
        T=T,
        T_max=spec["T_max"],
        level_min=spec["level_min"],
        level_max=spec["level_max"],
        rate_max=spec["rate_max"],
        margin=spec["margin"],
        objective=spec["objective"],
        smoothness=spec["smoothness"],
        K=spec["intervals"],
        method=spec["method"],
        degree=spec["degree"],
        verify_slack=spec["verify_slack"],
        level_start=ls,
        jam_rate_fraction=scene.solver["jam_rate_fraction"],
    )


def _state_from_run(scene: Scene, spec: dict, key) -> np.ndarray:
    """The jammed orientation a homogeneous ``jamctl run`` left (``summary.json`` of that run,
    case ``start_case``); ``start_level`` must be that case's level."""
    import json
    from pathlib import Path

    if not isinstance(spec["start_run"], str):
        raise SceneError(
            f"{key('start_run')}: the summary.json of an earlier jamctl run is "
            'required with start = "run"'
        )
    path = Path(spec["start_run"])
    if not path.is_absolute():
        path = scene.path.parent / path
    try:
        summ = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise SceneError(f"{key('start_run')}: cannot read {path} ({e})") from None
    cases = {str(c.get("label")): c for c in summ.get("cases", [])}
    case = cases.get(str(spec["start_case"]))
    if case is None:
        raise SceneError(
            f"{key('start_case')}: {spec['start_case']!r} not in {path}; allowed: "
            f"{', '.join(cases)}"
        )
    if not case.get("A_at_jam"):
        raise SceneError(
            f"{key('start_case')}: case {spec['start_case']!r} of {path} did not "
            "jam (or was not a homogeneous run)"
        )
    A = np.array(case["A_at_jam"], float)
    if abs(A[0, 2]) > 1e-12 or abs(A[1, 2]) > 1e-12:
        raise SceneError(
            f"{key('start_run')}: the protocol is planar; the jammed state has "
            "out-of-plane components"
        )
    if summ.get("parameters", {}).get("rg") != scene.parameters["rg"]:
        raise SceneError(
            f"{key('start_run')}: that run has rg = "
            f"{summ.get('parameters', {}).get('rg')}, this scene rg = "
            f"{scene.parameters['rg']}"
        )
    spec["start_level"] = float(case["tau_b_ratio"])
    return np.array([A[0, 0], A[1, 1], A[0, 1]])


def _goal_strain(spec, rg, mu_s, coupling, a0, s, key) -> float:
    """The goal as a strain. An orientation goal (|A - A_s| <= tol, A_s the steady state in the
    protocol direction) is converted exactly: A(gamma) does not depend on the protocol, so the
    goal is the strain after which the path stays within tol."""
    tol = spec["goal_orientation_tol"]
    if tol is None:
        return float(spec["goal_strain"])
    a_s = strain.steady_state(rg, s)
    gam, X = strain.trajectory(a0, s, 60.0, rg, mu_s, coupling, npts=6000)
    dist = np.max(np.abs(X - a_s), axis=1)
    outside = np.nonzero(dist > tol)[0]
    if len(outside) and outside[-1] == len(gam) - 1:
        raise SceneError(f"{key('goal_orientation_tol')}: not reached within a strain of 60")
    return float(gam[outside[-1] + 1]) if len(outside) else 0.0


def _cell(prob: Problem):
    """Symbolic per-time DAE of the protocol: (a, z, tau) -> ode, alg, [gamma_dot, tau*omega]."""
    a = ca.SX.sym("a", 3)
    z = ca.SX.sym("z", 2)
    tau = ca.SX.sym("tau")
    om, adot, alg = dae.cell_equations(
        a,
        z[0],
        z[1],
        tau,
        prob.s,
        1.0,
        model.shape_functions(prob.rg),
        prob.mu_s,
        prob.mu_1,
        prob.H_over_d,
        1.0 if prob.coupling else 0.0,
        "planar",
        prob.beta,
    )
    tcr = model.critical_shear(
        a, prob.s, prob.rg, prob.mu_s, 1.0 if prob.coupling else 0.0, "planar"
    )
    f = ca.Function("f", [a, z, tau], [adot, alg, ca.vertcat(om, tau * om, tau**2)])
    # consistent algebraic start from the closed form (flowing cell): p, u
    p = model.flowing_pressure(tau, a, prob.s, prob.rg, 1.0 if prob.coupling else 0.0, "planar")
    u = model.flowing_excess_friction(tau, p, a, prob.rg, prob.mu_s, prob.mu_1)
    z0 = ca.Function("z0", [a, tau], [ca.vertcat(p, u)])
    return f, z0, ca.Function("tau_cr", [a], [tcr])


def path_facts(prob: Problem) -> dict:
    """Threshold along the (protocol-independent) strain path and the fastest reversal.

    The largest tau_cr on [0, gamma_goal] is found exactly (the Newton root of dtau_cr/dgamma of
    :mod:`jamctl.critical`, or an end point); the time to the goal at a constant level is the
    integral of d gamma / omega(A(gamma)), integrated with the path by CVODES.
    """
    R = Reversal(prob.rg, prob.mu_s, prob.coupling, s=prob.s, a0=prob.a0)
    ex = R.extrema(minimum=False)
    cands = [(ex["tau_cr_0_ratio"], 0.0), (R.ratio(R.state(prob.gamma_goal)), prob.gamma_goal)]
    if 0 < ex["gamma_at_max"] <= prob.gamma_goal:
        cands.append((ex["tau_cr_max_ratio"], ex["gamma_at_max"]))
    thr, g_thr = max(cands)
    facts = {
        "threshold_max": float(thr),
        "gamma_at_threshold_max": float(g_thr),
        "level_needed": float((1 + prob.margin) * thr),
        "threshold_0": float(cands[0][0]),
        "level_needed_0": float((1 + prob.margin) * cands[0][0]),
    }
    T_of = _time_to_goal_function(prob)

    def t_to_goal(level):
        """Time to reach the goal at a constant level (inf if it jams on the way)."""
        if level <= thr:
            return np.inf
        return float(T_of(prob.a0, level * prob.tau_s))

    facts["t_to_goal"] = t_to_goal
    # fastest reversal: level_max throughout (a lower bound when the start level is fixed and
    # the rate is bounded: then the check is left to the solver)
    facts["T_fastest"] = t_to_goal(prob.level_max)
    return facts


def _time_to_goal_function(prob: Problem) -> ca.Function:
    """``(a0, tau) -> t(gamma_goal)``: dA/dgamma = A_dot/omega, dt/dgamma = 1/omega (CVODES)."""
    f, z0f, _ = _cell(prob)
    a = ca.SX.sym("a", 3)
    tau = ca.SX.sym("tau")
    adot, _, qd = f(a, z0f(a, tau), tau)
    om = qd[0]
    ode = {"x": a, "p": tau, "ode": prob.gamma_goal * adot / om, "quad": prob.gamma_goal / om}
    F = ca.integrator("t_goal", "cvodes", ode, 0.0, 1.0, {"reltol": 1e-11, "abstol": 1e-13})
    a0 = ca.MX.sym("a0", 3)
    t = ca.MX.sym("t")
    return ca.Function("t_to_goal", [a0, t], [F(x0=a0, p=t)["qf"]])


def check_feasible(prob: Problem, facts: dict) -> None:
    """One-line explanations of infeasible problems."""
    if prob.level_max < facts["level_needed"]:
        raise Infeasible(
            f"infeasible: the traction bound {prob.level_max:.4g} is below the jamming threshold "
            f"{facts['threshold_max']:.4g} x (1 + margin {prob.margin:g}) = "
            f"{facts['level_needed']:.4g} for r_g = {prob.rg:g}"
        )
    if prob.level_start is not None and prob.level_start < facts["level_needed_0"]:
        raise Infeasible(
            f"infeasible: the start level {prob.level_start:.4g} is below the jamming threshold "
            f"at the reversal {facts['threshold_0']:.4g} x (1 + margin {prob.margin:g})"
        )
    if prob.T is not None and prob.T < facts["T_fastest"]:
        raise Infeasible(
            f"infeasible: the time budget {prob.T:.4g} is shorter than the fastest reversal "
            f"{facts['T_fastest']:.4g} (|tau_b| = {prob.level_max:g} tau_cr^s throughout) to "
            f"gamma = {prob.gamma_goal:g} for r_g = {prob.rg:g}"
        )


# --------------------------------------------------------------------------------------------
# baselines
# --------------------------------------------------------------------------------------------
def _objective_constant(prob: Problem, level: float, T: float) -> float:
    tau = level * prob.tau_s
    return {"work": tau * prob.gamma_goal, "time": T, "peak": level, "effort": tau**2 * T}[
        prob.objective
    ]


def baselines(prob: Problem, facts: dict) -> dict:
    """Constant tractions: the one that just avoids jamming (with the margin), and the one that
    completes the reversal exactly at T (fixed-T problems; it may violate the margin)."""
    from scipy.optimize import brentq

    out = {}
    lv = max(facts["level_needed"], prob.level_min)
    if lv <= prob.level_max:
        T = facts["t_to_goal"](lv)
        out["constant_just_safe"] = {
            "level": lv,
            "T": T,
            "value": _objective_constant(prob, lv, T),
            "meets_time_budget": prob.T is None or T <= prob.T,
        }
    if prob.T is not None:
        f = lambda L: facts["t_to_goal"](L) - prob.T
        lo = max(facts["threshold_max"] * (1 + 1e-6), prob.level_min)
        if f(prob.level_max) <= 0:
            L = lo if f(lo) <= 0 else brentq(f, lo, prob.level_max, xtol=1e-12)
            out["constant_on_time"] = {
                "level": L,
                "T": prob.T,
                "value": _objective_constant(prob, L, prob.T),
                "respects_margin": bool(L >= facts["level_needed"]),
            }
    return out


# --------------------------------------------------------------------------------------------
# transcriptions
# --------------------------------------------------------------------------------------------
def _radau(d):
    """Radau collocation points, differentiation matrix C and quadrature weights B on [0, 1]."""
    tau = np.r_[0.0, ca.collocation_points(d, "radau")]
    C, B = np.zeros((d + 1, d + 1)), np.zeros(d + 1)
    for j in range(d + 1):
        p = np.poly1d([1.0])
        for r in range(d + 1):
            if r != j:
                p *= np.poly1d([1.0, -tau[r]]) / (tau[j] - tau[r])
        dp = np.polyder(p)
        for r in range(d + 1):
            C[j, r] = dp(tau[r])
        B[j] = np.polyint(p)(1.0)
    return tau, C, B


def solve(prob: Problem, warm: dict | None = None) -> dict:
    """Transcribe and solve; returns schedule, objective value and solver statistics."""
    facts = path_facts(prob)
    check_feasible(prob, facts)
    f, z0f, tcr = _cell(prob)
    K = prob.K
    g_lv, g_X, g_T = _guess(prob, facts, warm, f, z0f)
    opti = ca.Opti()
    L = opti.variable(K + 1)  # traction levels at the nodes
    X = opti.variable(3, K + 1)  # orientation at the nodes
    Tvar = opti.variable() if prob.T is None else prob.T
    h = Tvar / K
    gam, work, effort = 0, 0, 0
    tau = L * prob.tau_s
    opti.subject_to(X[:, 0] == prob.a0)
    if prob.method == "collocation":
        ct, C, B = _radau(prob.degree)
        for k in range(K):
            Xc = opti.variable(3, prob.degree)
            Zc = opti.variable(2, prob.degree)
            # a simple bound keeps IPOPT's iterates where the model is defined (p > 0): without
            # it a step can reach sqrt(p < 0) = NaN
            opti.subject_to(Zc[0, :] >= 1e-3)
            xs = [X[:, k]] + [Xc[:, j] for j in range(prob.degree)]
            for j in range(1, prob.degree + 1):
                tj = tau[k] + (tau[k + 1] - tau[k]) * ct[j]
                xg = g_X[:, k] + (g_X[:, k + 1] - g_X[:, k]) * ct[j]
                lg = g_lv[k] + (g_lv[k + 1] - g_lv[k]) * ct[j]
                opti.set_initial(Xc[:, j - 1], xg)
                opti.set_initial(Zc[:, j - 1], np.array(z0f(xg, lg * prob.tau_s)).ravel())
                adot, alg, qd = f(xs[j], Zc[:, j - 1], tj)
                opti.subject_to(sum(C[r, j] * xs[r] for r in range(prob.degree + 1)) == h * adot)
                opti.subject_to(alg == 0)
                opti.subject_to(tj >= (1 + prob.margin) * tcr(xs[j]))
                gam += B[j] * h * qd[0]
                work += B[j] * h * qd[1]
                effort += B[j] * h * qd[2]
            opti.subject_to(X[:, k + 1] == xs[-1])
    else:
        F = _shooting_integrator(prob, f, z0f)
        # node states stay orientation tensors (0 <= A_xx, A_yy, A_zz; |A_xy| <= 1/2): outside,
        # the closed-form pressure can turn negative and the integrator returns NaN
        opti.subject_to(opti.bounded(0, X[0:2, 1:], 1))
        opti.subject_to(X[0, 1:] + X[1, 1:] <= 1)
        opti.subject_to(opti.bounded(-0.5, X[2, 1:], 0.5))
        for k in range(K):
            r = F(x0=X[:, k], p=ca.vertcat(h, tau[k], tau[k + 1]))
            opti.subject_to(X[:, k + 1] == r["xf"])
            gam += r["qf"][0]
            work += r["qf"][1]
            effort += r["qf"][2]
    for k in range(K + 1):
        opti.subject_to(tau[k] >= (1 + prob.margin) * tcr(X[:, k]))
    opti.subject_to(opti.bounded(prob.level_min, L, prob.level_max))
    if prob.level_start is not None:
        opti.subject_to(L[0] == prob.level_start)
    opti.subject_to(opti.bounded(-prob.rate_max * h, L[1:] - L[:-1], prob.rate_max * h))
    opti.subject_to(gam >= prob.gamma_goal)
    if prob.T is None:
        opti.subject_to(opti.bounded(1e-3, Tvar, prob.T_max))
    peak = opti.variable()
    opti.subject_to(L <= peak)
    J = {"work": work, "time": Tvar, "peak": peak, "effort": effort}[prob.objective]
    smooth = prob.smoothness * ca.sumsqr(L[1:] - L[:-1])
    opti.minimize(J + smooth)
    opti.set_initial(L, g_lv)
    opti.set_initial(X, g_X)
    opti.set_initial(peak, float(np.max(g_lv)))
    if prob.T is None:
        opti.set_initial(Tvar, g_T)
    opti.solver(
        "ipopt",
        {
            "print_time": False,
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "ipopt.max_iter": 3000,
            "ipopt.tol": 1e-8,
        },
    )
    t0 = time.perf_counter()
    try:
        sol = opti.solve()
        status = "Solve_Succeeded"
    except RuntimeError as err:
        interrupt.check(err)
        sol = opti.debug
        status = opti.stats().get("return_status", "failed")
    wall = time.perf_counter() - t0
    st = opti.stats()
    Tval = float(sol.value(Tvar)) if prob.T is None else prob.T
    levels = np.array(sol.value(L)).ravel()
    return {
        "status": status,
        "success": bool(st.get("success", False)),
        "iterations": int(st.get("iter_count", -1)),
        "wall_s": wall,
        "value": float(sol.value(J)),
        "T": Tval,
        "levels": levels,
        "times": np.linspace(0.0, Tval, K + 1),
        "X": np.array(sol.value(X)),
        "gamma_T": float(sol.value(gam)),
        "facts": facts,
    }


def _shooting_integrator(prob: Problem, f, z0f):
    """One control interval (scaled time, traction linear) for multiple shooting.

    The algebraic variables are replaced by their exact closed form (the same expressions that
    give IDAS its consistent start), so the interval is an ODE for CVODES: IDAS's forward and
    adjoint sensitivities fail at t = 0 here (IDA_ERR_FAIL / repeated error-test failures),
    because the sensitivity start of the algebraic part is not made consistent without calc_ic.
    """
    a = ca.SX.sym("a", 3)
    pr = ca.SX.sym("p", 3)  # h, tau_k, tau_k+1
    sg = ca.SX.sym("sigma")
    tau = pr[1] + (pr[2] - pr[1]) * sg
    adot, _, qd = f(a, z0f(a, tau), tau)
    ode = {"t": sg, "x": a, "p": pr, "ode": pr[0] * adot, "quad": pr[0] * qd}
    return ca.integrator(
        "shoot",
        "cvodes",
        ode,
        0.0,
        1.0,
        {"reltol": 1e-10, "abstol": 1e-12, "quad_err_con": True, "disable_internal_warnings": True},
    )


def _guess(prob, facts, warm, f, z0f):
    """``(levels, node states, T)``: a warm start, or a forward simulation (the shooting
    integrator) at a constant traction just above the margin. For multiple shooting with a time
    budget the constant is also fast enough to reach the goal in time (the on-time constant),
    which makes the guess feasible. Measured on the least-work scene: multiple shooting from the
    margin-only guess ended in IPOPT's Restoration_Failed, from the on-time guess it converges
    (18 iterations); collocation converges from the margin-only guess (66 iterations) but reports
    Infeasible_Problem_Detected from the on-time one, so each method keeps the guess it solves
    from."""
    if warm is not None:
        return np.asarray(warm["levels"]), np.asarray(warm["X"]), warm["T"]
    lv = min(max(facts["level_needed"] * 1.02, prob.level_min), prob.level_max)
    on_time = prob.method == "multiple-shooting" and prob.T is not None
    if on_time and facts["t_to_goal"](lv) > prob.T:
        from scipy.optimize import brentq

        late = lambda L: facts["t_to_goal"](L) - prob.T
        if late(prob.level_max) < 0:
            lv = min(brentq(late, lv, prob.level_max, xtol=1e-12) * (1 + 5e-4), prob.level_max)
    if prob.level_start is not None:  # ramp at the rate bound from the start level
        lv = max(lv, prob.level_start)
    T = facts["t_to_goal"](lv) if prob.T is None else prob.T
    times = np.linspace(0.0, T, prob.K + 1)
    levels = np.full(prob.K + 1, lv)
    if prob.level_start is not None:
        levels = np.minimum(lv, prob.level_start + prob.rate_max * times)
    F = _shooting_integrator(prob, f, z0f)
    xs = [prob.a0]
    for k in range(prob.K):
        r = F(x0=xs[-1], p=[T / prob.K, levels[k] * prob.tau_s, levels[k + 1] * prob.tau_s])
        xs.append(np.array(r["xf"]).ravel())
    return levels, np.array(xs).T, T


# --------------------------------------------------------------------------------------------
# verification by the foundation's simulator
# --------------------------------------------------------------------------------------------
def verify(prob: Problem, times, levels, points_per_interval: int = 20) -> dict:
    """Forward-simulate the schedule (IDAS, reltol 1e-10) and check margin and goal between the
    control points."""
    s = prob.s
    setup = Setup(
        cells=1,
        reduction="planar",
        a0=prob.a0[None, :],
        rg=np.array([prob.rg]),
        mu_s=prob.mu_s,
        mu_1=prob.mu_1,
        beta=prob.beta,
        H_over_d=prob.H_over_d,
        alpha=0.0,
        coupling=prob.coupling,
        tau_scale=prob.tau_s,
        omega_ref=prob.omega_ref,
        jam_rate_fraction=prob.jam_rate_fraction,
        reltol=1e-10,
        abstol=1e-12,
        output_dt=(times[-1] - times[0]) / (len(times) - 1) / points_per_interval,
    )
    pre = prob.start_level * (-s) if prob.start_jammed else -s * max(levels[0], 1.0 + 1e-3)
    pts = tuple((float(t), float(s * lv)) for t, lv in zip(times, levels))
    tr = Simulator(setup).run(Schedule(pre=pre, points=pts))
    fn = strain.strain_functions("planar")
    q = [prob.rg, prob.mu_s, 1.0 if prob.coupling else 0.0]
    X = np.asarray(tr.x)
    t = np.asarray(tr.t)
    keep = t > 0
    tcr = np.array(fn.tau_cr.map(int(keep.sum()))(X[keep, :3].T, s, q)).ravel() / prob.tau_s
    lv = np.abs(np.asarray(tr.level)[keep])
    margin = lv / tcr - 1.0
    gamma = s * X[keep, -1] - (s * X[0, -1])
    jammed = any(e[1] == "jam" and e[0] > 0 for e in tr.events)
    # verified: no jamming, the goal strain reached (to verify_slack relative: the transcription's
    # discretisation error) and the margin held between the control points (to verify_slack)
    ok = (
        not jammed
        and float(gamma[-1]) >= prob.gamma_goal * (1 - prob.verify_slack)
        and float(margin.min()) >= prob.margin - prob.verify_slack
    )
    return {
        "verified": bool(ok),
        "min_margin": float(margin.min()),
        "jammed": bool(jammed),
        "gamma_final": float(gamma[-1]),
        "t": t[keep],
        "level": lv,
        "margin": margin,
        "rate": np.asarray(tr.omega)[keep, 0],
        "gamma": gamma,
    }


# --------------------------------------------------------------------------------------------
# the job: solve, verify, compare, write
# --------------------------------------------------------------------------------------------
def run_protocol(scene: Scene, out, method: str | None = None, quiet: bool = False) -> dict:
    """``jamctl protocol``: protocol.json, protocol.csv (schedule + simulated response), PNG."""

    from jamctl.io.output import write_csv, write_json

    prob = problem_from_scene(scene, method)
    res = solve(prob)
    if res["status"] != "Solve_Succeeded":  # never a result file that looks like success
        raise SolverError(
            f"IPOPT {res['status']} after {res['iterations']} iterations ({prob.method}, "
            f"{prob.K} intervals); no result written"
        )
    base = baselines(prob, res["facts"])
    ver = verify(prob, res["times"], res["levels"])
    result = {
        "scene": scene.name,
        "description": scene.description,
        "objective": prob.objective,
        "value": res["value"],
        "value_units": {
            "work": "sigma_n x strain",
            "time": "t_hat",
            "peak": "tau_b/tau_cr^s",
            "effort": "sigma_n^2 x t_hat",
        }[prob.objective],
        "baselines": {k: v["value"] for k, v in base.items()},
        "baseline_details": base,
        "schedule": [[float(t), float(prob.s * lv)] for t, lv in zip(res["times"], res["levels"])],
        "T": res["T"],
        "gamma_goal": prob.gamma_goal,
        "gamma_reached": ver["gamma_final"],
        "verified": ver["verified"],
        "min_margin": ver["min_margin"],
        "margin": prob.margin,
        "jammed_in_verification": ver["jammed"],
        "threshold_along_path": res["facts"]["threshold_max"],
        "solver": {
            "status": res["status"],
            "iterations": res["iterations"],
            "wall_s": round(res["wall_s"], 3),
            "method": prob.method,
            "intervals": prob.K,
        },
        "start": "jammed" if prob.start_jammed else "steady",
        "direction": prob.s,
    }
    write_json(out / "protocol.json", result)
    lv_sched = np.interp(ver["t"], res["times"], res["levels"])
    write_csv(
        out / "protocol.csv",
        ["t_hat", "tau_b_ratio", "shear_rate", "gamma", "tau_cr_over_tau_b", "margin"],
        [
            [float(t), float(prob.s * l), float(r), float(g), float(1 / (1 + m)), float(m)]
            for t, l, r, g, m in zip(ver["t"], lv_sched, ver["rate"], ver["gamma"], ver["margin"])
        ],
    )
    _plot(out / "protocol.png", prob, res, ver, base, scene)
    if not quiet:
        log.info(
            f"  {prob.objective} = {res['value']:.6g} ({prob.method}, {res['status']}, "
            f"{res['iterations']} iterations, {res['wall_s']:.2f} s); baselines: "
            + ", ".join(f"{k} {v:.6g}" for k, v in result["baselines"].items())
            + f"; verified {ver['verified']} (min margin {ver['min_margin']:.4f})"
        )
    return result


def _plot(path, prob, res, ver, base, scene):
    from jamctl.io import plots

    fig, ax = plots.subplots(3, 1, figsize=(7, 8), sharex=True)
    ax[0].plot(res["times"], res["levels"], "o-", ms=3, label="optimal")
    for k, b in base.items():
        ax[0].axhline(b["level"], ls="--", lw=0.8, label=f"{k} ({b['level']:.3f})")
    ax[0].set_ylabel(r"$|\tau_b|/\tau_{cr}^s$")
    ax[0].legend(fontsize=7)
    ax[1].plot(ver["t"], ver["rate"])
    ax[1].set_ylabel(r"$d\gamma/d\hat t$ (verification)")
    ax[2].plot(ver["t"], 1 / (1 + ver["margin"]))
    ax[2].axhline(1 / (1 + prob.margin), color="r", ls=":", label="margin bound")
    ax[2].set_ylabel(r"$\tau_{cr}/|\tau_b|$")
    ax[2].set_xlabel(r"$\hat t$")
    ax[2].legend(fontsize=7)
    ax[0].set_title(
        f"{scene.name}: {prob.objective} = {res['value']:.5g}, verified = {ver['verified']}",
        fontsize=9,
    )
    plots.save(fig, path)
