"""Protocol transcriptions: direct collocation (Radau) and direct multiple shooting of the
homogeneous layer, solved by IPOPT through CasADi Opti."""

from __future__ import annotations

import time
from functools import lru_cache

import casadi as ca
import numpy as np

from jamctl import interrupt
from jamctl.errors import SolverError
from jamctl.integrators import integrator
from jamctl.solvers.protocol.problem import Problem, _cell, check_feasible, path_facts
from jamctl.solvers.roots import illinois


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
    """Transcribe and solve one design; returns schedule, objective value and solver
    statistics (``warm``: an earlier result of the same problem as the start)."""
    facts = path_facts(prob)
    check_feasible(prob, facts)
    g_lv, g_X, g_T = _guess(prob, facts, warm)
    res = solve_scenarios([prob], prob, g_lv, g_T, [g_X], "mean")
    res.update(X=res.pop("X")[0], gamma_T=res["gamma_T"][0], facts=facts)
    return res


def solve_scenarios(probs: list[Problem], nominal: Problem, g_lv, g_T: float, g_Xs: list,
                    aggregate: str) -> dict:  # fmt: skip
    """The OCP of one traction schedule for one or more scenarios (a robust design).

    The levels ``L`` are in units of ``nominal.tau_s``; every scenario has its own trajectory
    (its method's variables), keeps the margin to its own tau_cr and reaches its own goal. The
    objective is the mean over the scenarios, or their worst (``aggregate = "worst"``, an
    epigraph, for work and effort). ``g_lv``, ``g_T``, ``g_Xs``: the start (levels, T, every
    scenario's node states)."""
    K = nominal.K
    opti = ca.Opti()
    L = opti.variable(K + 1)  # traction levels at the nodes
    opti.set_initial(L, g_lv)
    Tvar = opti.variable() if nominal.T is None else nominal.T
    h = Tvar / K
    tau = L * nominal.tau_s  # the physical traction (sigma_n units) every scenario feels
    ints, Xs, g_tau = [], [], np.asarray(g_lv, float) * nominal.tau_s
    for p, g_X in zip(probs, g_Xs):
        X, q = trajectory(opti, p, tau, h, g_tau, np.asarray(g_X, float))
        Xs.append(X)
        ints.append(q)
    peak = actuator(opti, nominal, L, h, Tvar)
    obj = nominal.objective
    per = [{"work": q[1], "effort": q[2], "time": Tvar, "peak": peak}[obj] for q in ints]
    if aggregate == "worst" and obj in ("work", "effort") and len(per) > 1:
        J = opti.variable()
        opti.subject_to(J >= ca.vertcat(*per))
    else:
        J = sum(per) / len(per)
    opti.minimize(J + nominal.smoothness * ca.sumsqr(L[1:] - L[:-1]))
    if nominal.T is None:
        opti.set_initial(Tvar, g_T)
    if not isinstance(J, (int, float)) and J.is_symbolic():  # the epigraph: start at the worst
        opti.set_initial(J, max(float(opti.value(e, opti.initial())) for e in per))
    sol, status, st, wall = solve_ipopt(opti, expand=nominal.method == "collocation")
    Tval = float(sol.value(Tvar)) if nominal.T is None else nominal.T
    return {
        "status": status,
        "success": bool(st.get("success", False)),
        "iterations": int(st.get("iter_count", -1)),
        "wall_s": wall,
        "value": float(sol.value(J)),
        "per_scenario": [float(sol.value(e)) for e in per],
        "T": Tval,
        "levels": np.array(sol.value(L)).ravel(),
        "times": np.linspace(0.0, Tval, K + 1),
        "X": [np.array(sol.value(X)) for X in Xs],
        "gamma_T": [float(sol.value(q[0])) for q in ints],
    }


def trajectory(opti, prob: Problem, tau, h, g_tau, g_X):
    """One scenario's state trajectory under the traction nodes ``tau`` (sigma_n units), in
    ``prob.method``: the node states ``X`` (3 x K+1) from ``prob.a0``, the margin to
    ``prob``'s tau_cr at every node (and collocation point) and its goal strain. ``g_tau``,
    ``g_X``: the start. Returns ``(X, [gamma, work, effort])``."""
    f, z0f, tcr = _cell(prob)
    X = opti.variable(3, prob.K + 1)  # orientation at the nodes
    opti.subject_to(X[:, 0] == prob.a0)
    opti.set_initial(X, g_X)
    if prob.method == "collocation":
        q = collocate(opti, prob, (f, z0f, tcr), X, h, tau, g_tau, g_X)
    else:
        q = shoot(opti, _shooting_integrator(prob, f, z0f), X, h, tau)
    # one vector constraint per kind (Opti's subject_to costs ~0.5-1.6 ms a call, whatever its
    # size), the rows in the order of one call per node
    margins = ca.vertcat(*[tcr(X[:, k]) for k in range(prob.K + 1)])
    opti.subject_to(tau[: prob.K + 1] >= (1 + prob.margin) * margins)
    opti.subject_to(q[0] >= prob.gamma_goal)
    return X, q


def collocate(opti, prob: Problem, cell, X, h, tau, g_tau, g_X):
    """Radau collocation (degree ``prob.degree``) of the layer DAE on every interval: the DAE
    residuals and the margin at the collocation points; returns [gamma, work, effort]."""
    f, z0f, tcr = cell
    ct, C, B = _radau(prob.degree)
    q = [0, 0, 0]
    rows = {"p": [], "coll": [], "slope": [], "alg": [], "t": [], "tcr": [], "end": [], "x": []}
    for k in range(prob.K):
        Xc = opti.variable(3, prob.degree)
        Zc = opti.variable(2, prob.degree)
        # a simple bound keeps IPOPT's iterates where the model is defined (p > 0): without
        # it a step can reach sqrt(p < 0) = NaN
        rows["p"].append(Zc[0, :].T)
        xs = [X[:, k]] + [Xc[:, j] for j in range(prob.degree)]
        for j in range(1, prob.degree + 1):
            tj = tau[k] + (tau[k + 1] - tau[k]) * ct[j]
            xg = g_X[:, k] + (g_X[:, k + 1] - g_X[:, k]) * ct[j]
            tg = g_tau[k] + (g_tau[k + 1] - g_tau[k]) * ct[j]
            opti.set_initial(Xc[:, j - 1], xg)
            opti.set_initial(Zc[:, j - 1], np.array(z0f(xg, tg)).ravel())
            adot, alg, qd = f(xs[j], Zc[:, j - 1], tj)
            rows["coll"].append(sum(C[r, j] * xs[r] for r in range(prob.degree + 1)))
            rows["slope"].append(h * adot)
            rows["alg"].append(alg)
            rows["t"].append(tj)
            rows["tcr"].append(tcr(xs[j]))
            for i in range(3):
                q[i] += B[j] * h * qd[i]
        rows["end"].append(X[:, k + 1])
        rows["x"].append(xs[-1])
    # one vector constraint per kind (Opti's subject_to costs ~0.5-1.6 ms a call, whatever
    # its size): the DAE at the collocation points, the margin there, continuity
    v = {key: ca.vertcat(*r) for key, r in rows.items()}
    opti.subject_to(v["p"] >= 1e-3)
    opti.subject_to(v["coll"] == v["slope"])
    opti.subject_to(v["alg"] == 0)
    opti.subject_to(v["t"] >= (1 + prob.margin) * v["tcr"])
    opti.subject_to(v["end"] == v["x"])
    return q


def shoot(opti, F, X, h, tau, extra=()):
    """Multiple-shooting constraints of one state trajectory ``X`` (3 x K+1) under the
    traction nodes ``tau``: continuity by the interval integrator ``F``, node states kept
    orientation tensors; returns [gamma, work, effort]. ``h``: the interval length, or a list
    of one per interval; ``extra``: further parameters of ``F`` (an estimator's)."""
    # node states stay orientation tensors (0 <= A_xx, A_yy, A_zz; |A_xy| <= 1/2): outside,
    # the closed-form pressure can turn negative and the integrator returns NaN
    opti.subject_to(opti.bounded(0, X[0:2, 1:], 1))
    opti.subject_to(X[0, 1:] + X[1, 1:] <= 1)
    opti.subject_to(opti.bounded(-0.5, X[2, 1:], 0.5))
    q, ends = 0, []
    for k in range(X.shape[1] - 1):
        hk = h[k] if isinstance(h, list) else h
        r = F(x0=X[:, k], p=ca.vertcat(hk, tau[k], tau[k + 1], *extra))
        ends.append(r["xf"])
        q += r["qf"]
    opti.subject_to(ca.vec(X[:, 1:]) == ca.vertcat(*ends))  # continuity, interval by interval
    return [q[0], q[1], q[2]]


def actuator(opti, prob: Problem, L, h, Tvar):
    """The actuator's constraints on the levels ``L`` (bounds, start level, rate) and on a free
    final time; returns the peak-level variable (L <= peak) when the objective is the peak, else
    None (a free variable that costs nothing makes the Hessian singular)."""
    opti.subject_to(opti.bounded(prob.level_min, L, prob.level_max))
    if prob.level_start is not None:
        opti.subject_to(L[0] == prob.level_start)
    opti.subject_to(opti.bounded(-prob.rate_max * h, L[1:] - L[:-1], prob.rate_max * h))
    if prob.T is None:
        opti.subject_to(opti.bounded(1e-3, Tvar, prob.T_max))
    if prob.objective != "peak":
        return None
    peak = opti.variable()
    opti.subject_to(L <= peak)
    opti.set_initial(peak, float(np.max(opti.value(L, opti.initial()))))
    return peak


#: IPOPT's options for every protocol design (exact Hessian, IPOPT's default: measured against
#: limited-memory BFGS on robust designs, which failed or took 10x the iterations). CasADi passes
#: the simple bounds (levels, node states) to IPOPT as variable bounds, which its iterates keep
#: strictly: as general constraints, a robust design's first full step could leave them, jam a
#: scenario (zero rate, zero gradient) and end in Infeasible_Problem_Detected.
IPOPT_OPTIONS = {
    "detect_simple_bounds": True,
    "print_time": False,
    "ipopt.print_level": 0,
    "show_eval_warnings": False,  # NaN trial points are IPOPT's to handle, not a flood
    "ipopt.sb": "yes",
    "ipopt.max_iter": 3000,
    "ipopt.tol": 1e-8,
}


def solve_ipopt(opti, expand: bool = False):
    """IPOPT on an Opti problem: ``(solution or last iterate, status, stats, wall s)``; a
    failure is a status, never an exception (except an interruption). ``expand``: the NLP's
    functions expanded into one SX graph (measured: collocation of the least-work design 0.27 s
    in IPOPT instead of 1.0 s; multiple shooting with RK4 slower expanded, 1.2 s instead of 0.34 s,
    and impossible with CVODES)."""
    opti.solver("ipopt", {**IPOPT_OPTIONS, "expand": expand})
    return run_ipopt(opti)


def run_ipopt(opti):
    """Solve an Opti problem whose solver is set (again: a parametric problem re-solved with
    new values keeps its solver): ``(solution or last iterate, IPOPT's status, stats, wall s)``;
    a failure is a status, never an exception (except an interruption)."""
    from jamctl.io.progress import ProgressLine, verbose

    # IPOPT's iterations as progress (a robust design takes minutes): on a terminal where
    # jamctl's messages show, and to jamctl.on_progress / show_progress; only where someone
    # watches (Opti's callback cost 2.5 ms per iteration, 20 % of the least-work design)
    bar = ProgressLine(None, "IPOPT", not verbose(), unit=" iterations", delay=2.0)
    if bar.watched:
        opti.callback(bar.set)  # called with the iteration count, from 0
    t0 = time.perf_counter()
    try:
        sol = opti.solve()
        status = opti.stats().get("return_status", "Solve_Succeeded")
    except RuntimeError as err:
        interrupt.check(err)
        try:
            stats = opti.stats()
        except RuntimeError:  # IPOPT never ran (its set-up failed): nothing to report but that
            raise SolverError(f"IPOPT did not start: {' '.join(str(err).split())[-200:]}") from None
        sol = opti.debug
        status = stats.get("return_status", "failed")
    finally:
        if bar.watched:
            opti.callback()
        bar.close()
    return sol, status, opti.stats(), time.perf_counter() - t0


def _shooting_integrator(prob: Problem, f, z0f):
    """One control interval (scaled time sigma in [0, 1], traction linear) for multiple
    shooting: ``(x0, p = [h, tau_k, tau_k+1]) -> (xf, qf = [gamma, work, effort])``.

    The algebraic variables are replaced by their exact closed form (the same expressions that
    give IDAS its consistent start), so the interval is an ODE. ``prob.shooting``:

    - ``"rk4"`` (default): ``prob.shooting_steps`` classical RK4 steps, expanded into one SX
      function, so IPOPT's exact Hessian is a plain expression graph. Measured on the nominal
      design of the robust scene (30 intervals): 0.5 s in IPOPT against 15.8 s for CVODES, and
      at 4 steps the strain and work differ from CVODES's by 3e-7 and 4e-9 relative. The designed
      schedule is verified by the adaptive IDAS simulation either way.
    - ``"cvodes"``: adaptive CVODES (rtol 1e-10) with its forward and adjoint sensitivities. (IDAS
      on the DAE fails at t = 0 here, IDA_ERR_FAIL: the sensitivity start of the algebraic part is
      not made consistent without calc_ic.)
    """
    return _interval_integrator(f, z0f, prob.shooting, prob.shooting_steps)


@lru_cache(maxsize=128)
def _interval_integrator(f, z0f, shooting: str, steps: int):
    """:func:`_shooting_integrator` of one cell model (``f``, ``z0f`` from the cached
    :func:`.problem._cell`): built once per model and setting. A cell model with free
    parameters (``f(a, z, tau, theta)``, an estimator's) takes them after the traction:
    ``p = [h, tau_k, tau_k+1, theta]``."""
    a = ca.SX.sym("a", 3)
    free = [ca.SX.sym("theta", f.size1_in(3))] if f.n_in() > 3 else []  # estimated parameters
    pr = ca.vertcat(ca.SX.sym("p", 3), *free)  # h, tau_k, tau_k+1 (, theta)
    sg = ca.SX.sym("sigma")
    tau = pr[1] + (pr[2] - pr[1]) * sg
    adot, _, qd = f(a, z0f(a, tau, *free), tau, *free)
    ode = {"t": sg, "x": a, "p": pr, "ode": pr[0] * adot, "quad": pr[0] * qd}
    if shooting == "cvodes":
        return integrator("shoot", "cvodes", ode, rtol=1e-10, atol=1e-12, quad_err_con=True)
    F = integrator("shoot", "rk", ode, number_of_finite_elements=steps, simplify=True)
    return F.expand()


def _guess(prob, facts, warm):
    """``(levels, node states, T)``: a warm start, or a forward simulation (the shooting
    integrator) at a constant traction just above the margin. For multiple shooting with a time
    budget the constant is also fast enough to reach the goal in time (the on-time constant),
    which makes the guess feasible. Measured on the least-work scene when the simple bounds were
    general constraints: multiple shooting from the margin-only guess ended in IPOPT's
    Restoration_Failed, and collocation reported Infeasible_Problem_Detected from the on-time
    one, so each method got the guess it solved from. As IPOPT variable bounds, both converge
    from either guess there (multiple shooting in 9 iterations from the margin-only one,
    collocation in 21 from the on-time one); the choice is kept."""
    if warm is not None:
        return np.asarray(warm["levels"]), np.asarray(warm["X"]), warm["T"]
    lv = min(max(facts["level_needed"] * 1.02, prob.level_min), prob.level_max)
    on_time = prob.method == "multiple-shooting" and prob.T is not None
    if on_time and facts["t_to_goal"](lv) > prob.T:
        late = lambda L: facts["t_to_goal"](L) - prob.T
        if late(prob.level_max) < 0:
            lv = min(illinois(late, lv, prob.level_max, xtol=1e-12) * (1 + 5e-4), prob.level_max)
    if prob.level_start is not None:  # ramp at the rate bound from the start level
        lv = max(lv, prob.level_start)
    T = facts["t_to_goal"](lv) if prob.T is None else prob.T
    times = np.linspace(0.0, T, prob.K + 1)
    levels = np.full(prob.K + 1, lv)
    if prob.level_start is not None:
        levels = np.minimum(lv, prob.level_start + prob.rate_max * times)
    X, _ = simulate_nodes(prob, T, levels * prob.tau_s)
    return levels, X, T


def simulate_nodes(prob: Problem, T: float, taus, every_node: bool = False):
    """The node states (3 x K+1) and the integrals [gamma, work, effort] of ``prob`` under the
    piecewise-linear traction ``taus`` (sigma_n units, K+1 nodes on [0, T]), by the shooting
    integrator: a start for IPOPT and a cheap check of a candidate schedule. ``every_node``:
    the integrals from 0 to every node (3 x K+1) instead of their totals."""
    f, z0f, _ = _cell(prob)
    F = _shooting_integrator(prob, f, z0f)
    xs, qs = [np.asarray(prob.a0, float)], [np.zeros(3)]
    for k in range(prob.K):
        r = F(x0=xs[-1], p=[T / prob.K, taus[k], taus[k + 1]])
        xs.append(np.array(r["xf"]).ravel())
        qs.append(qs[-1] + np.array(r["qf"]).ravel())
    return np.array(xs).T, (np.array(qs).T if every_node else qs[-1])
