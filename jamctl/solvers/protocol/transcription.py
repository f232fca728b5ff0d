"""Protocol transcriptions: direct collocation (Radau) and direct multiple shooting of the
homogeneous layer, solved by IPOPT through CasADi Opti."""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from jamctl import interrupt
from jamctl.integrators import integrator
from jamctl.solvers.protocol.problem import Problem, _cell, check_feasible, path_facts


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
        gam, work, effort = shoot(opti, _shooting_integrator(prob, f, z0f), X, h, tau)
    for k in range(K + 1):
        opti.subject_to(tau[k] >= (1 + prob.margin) * tcr(X[:, k]))
    opti.subject_to(gam >= prob.gamma_goal)
    peak = actuator(opti, prob, L, h, Tvar)
    J = {"work": work, "time": Tvar, "peak": peak, "effort": effort}[prob.objective]
    smooth = prob.smoothness * ca.sumsqr(L[1:] - L[:-1])
    opti.minimize(J + smooth)
    opti.set_initial(L, g_lv)
    opti.set_initial(X, g_X)
    opti.set_initial(peak, float(np.max(g_lv)))
    if prob.T is None:
        opti.set_initial(Tvar, g_T)
    sol, status, st, wall = solve_ipopt(opti)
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


def shoot(opti, F, X, h, tau):
    """Multiple-shooting constraints of one state trajectory ``X`` (3 x K+1) under the
    traction nodes ``tau``: continuity by the interval integrator ``F``, node states kept
    orientation tensors; returns the strain, work and effort integrals."""
    # node states stay orientation tensors (0 <= A_xx, A_yy, A_zz; |A_xy| <= 1/2): outside,
    # the closed-form pressure can turn negative and the integrator returns NaN
    opti.subject_to(opti.bounded(0, X[0:2, 1:], 1))
    opti.subject_to(X[0, 1:] + X[1, 1:] <= 1)
    opti.subject_to(opti.bounded(-0.5, X[2, 1:], 0.5))
    gam = work = effort = 0
    for k in range(X.shape[1] - 1):
        r = F(x0=X[:, k], p=ca.vertcat(h, tau[k], tau[k + 1]))
        opti.subject_to(X[:, k + 1] == r["xf"])
        gam += r["qf"][0]
        work += r["qf"][1]
        effort += r["qf"][2]
    return gam, work, effort


def actuator(opti, prob: Problem, L, h, Tvar):
    """The actuator's constraints on the levels ``L`` (bounds, start level, rate) and on a free
    final time; returns the peak-level variable (L <= peak)."""
    opti.subject_to(opti.bounded(prob.level_min, L, prob.level_max))
    if prob.level_start is not None:
        opti.subject_to(L[0] == prob.level_start)
    opti.subject_to(opti.bounded(-prob.rate_max * h, L[1:] - L[:-1], prob.rate_max * h))
    if prob.T is None:
        opti.subject_to(opti.bounded(1e-3, Tvar, prob.T_max))
    peak = opti.variable()
    opti.subject_to(L <= peak)
    return peak


#: IPOPT's options for every protocol design (exact Hessian, IPOPT's default).
IPOPT_OPTIONS = {
    "print_time": False,
    "ipopt.print_level": 0,
    "show_eval_warnings": False,  # NaN trial points are IPOPT's to handle, not a flood
    "ipopt.sb": "yes",
    "ipopt.max_iter": 3000,
    "ipopt.tol": 1e-8,
}


def solve_ipopt(opti):
    """IPOPT on an Opti problem: ``(solution or last iterate, status, stats, wall s)``; a
    failure is a status, never an exception (except an interruption)."""
    opti.solver("ipopt", IPOPT_OPTIONS)
    t0 = time.perf_counter()
    try:
        sol = opti.solve()
        status = "Solve_Succeeded"
    except RuntimeError as err:
        interrupt.check(err)
        sol = opti.debug
        status = opti.stats().get("return_status", "failed")
    return sol, status, opti.stats(), time.perf_counter() - t0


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
    return integrator("shoot", "cvodes", ode, rtol=1e-10, atol=1e-12, quad_err_con=True)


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
