"""Robust protocol design: one traction schedule for a set of scenarios.

``[protocol.robust]``: the scenarios are shapes (``rg = [...]`` or ``rg_range = [lo, hi, K]``)
and/or parameter sets (``sets = [{mu_s = ..., psi_c = ..., normal_stress_coupling = ...}, ...]``),
each a full protocol problem of its own (:func:`.problem.problem_from_scene`), all driven by one
physical traction ``tau_b(t) = level(t) tau_cr^s`` of the nominal scene. One multi-scenario OCP
(direct multiple shooting, CVODES per interval and scenario): each scenario has its own state
trajectory, keeps the margin to its own tau_cr and reaches its own goal strain; the objective is
the worst case (epigraph) or the mean over the scenarios (``aggregate``).

Before IPOPT: the largest jamming threshold of any scenario (its own strain path, exact) above
the traction bound, or a scenario that cannot reach its goal in the time budget even at the
bound, is infeasible in one line. After: every scenario is verified by the independent simulator
and so are the midpoints between neighbouring sampled shapes (``midpoints``), for the robust and
for the nominal (single-scenario) design, side by side.
"""

from __future__ import annotations

from dataclasses import replace

import casadi as ca
import numpy as np

from jamctl.io import validate as v
from jamctl.io.settings import Parameters
from jamctl.solvers.protocol.problem import Infeasible, Problem, _cell, path_facts
from jamctl.solvers.protocol.problem import problem_from_scene as _single
from jamctl.solvers.protocol.transcription import (
    _shooting_integrator,
    actuator,
    shoot,
    solve_ipopt,
)
from jamctl.solvers.protocol.verification import verify

KEYS = {"rg", "rg_range", "sets", "aggregate", "midpoints"}


def scenarios(scene, spec: dict) -> tuple[list[tuple[str, dict]], list[tuple[str, dict]]]:
    """``(scenarios, midpoints)``: labels and parameter overrides, validated."""
    where = str(scene.path)
    unknown = sorted(set(spec) - KEYS)
    if unknown:
        raise v.InputError(f"{where}: protocol.robust.{unknown[0]}: unknown; allowed: "
                           f"{', '.join(sorted(KEYS))}")  # fmt: skip
    rgs = []
    if "rg" in spec:
        if not isinstance(spec["rg"], list) or not spec["rg"]:
            raise v.InputError(f"{where}: protocol.robust.rg: allowed: a list of shapes")
        rgs = [v.number(f"protocol.robust.rg[{i}]", r, v.OPEN_UNIT, where)
               for i, r in enumerate(spec["rg"])]  # fmt: skip
    if "rg_range" in spec:
        r = spec["rg_range"]
        if not (isinstance(r, list) and len(r) == 3):
            raise v.InputError(f"{where}: protocol.robust.rg_range: allowed: [lower, upper, K]")
        lo = v.number("protocol.robust.rg_range[0]", r[0], v.OPEN_UNIT, where)
        hi = v.number("protocol.robust.rg_range[1]", r[1], v.OPEN_UNIT, where)
        n = v.number("protocol.robust.rg_range[2]", r[2], v.Range(2, 200, integer=True), where)
        if hi <= lo:
            raise v.InputError(f"{where}: protocol.robust.rg_range: allowed: lower < upper")
        rgs += list(np.linspace(lo, hi, int(n)))
    rgs = sorted(set(float(r) for r in rgs))
    out = [(f"rg={r:.4g}", {"rg": r}) for r in rgs]
    sets = spec.get("sets", [])
    if not isinstance(sets, list) or not all(isinstance(s, dict) for s in sets):
        raise v.InputError(f"{where}: protocol.robust.sets: allowed: a list of tables")
    for k, s in enumerate(sets):
        bad = sorted(set(s) - set(Parameters.defaults()))
        if bad:
            raise v.InputError(f"{where}: protocol.robust.sets[{k}].{bad[0]}: unknown; allowed: "
                               "parameters keys")  # fmt: skip
        out.append((f"set {k}: " + ", ".join(f"{a}={b}" for a, b in s.items()), dict(s)))
    if not out:
        raise v.InputError(f"{where}: protocol.robust: no scenarios; allowed: rg, rg_range, sets")
    mids = []
    if v.boolean("protocol.robust.midpoints", spec.get("midpoints", True), where):
        mids = [(f"rg={0.5 * (a + b):.4g} (midpoint)", {"rg": 0.5 * (a + b)})
                for a, b in zip(rgs, rgs[1:])]  # fmt: skip
    return out, mids


def scenario_problem(scene, overrides: dict) -> Problem:
    """The protocol problem of the scene with parameter overrides (multiple shooting)."""
    P = Parameters.from_table({**dict(scene.parameters), **overrides}, str(scene.path))
    prot = {k: val for k, val in scene.protocol.items() if k != "robust"}
    return _single(replace(scene, parameters=P, protocol=prot), "multiple-shooting")


def check_robust_feasible(probs: list[Problem], labels, facts, nominal: Problem) -> None:
    """One-line explanations of a set of scenarios no single schedule can serve."""
    for p, lab, f in zip(probs, labels, facts):
        need = f["level_needed"] * p.tau_s / nominal.tau_s
        if need > nominal.level_max:
            raise Infeasible(
                f"infeasible: scenario {lab} needs |tau_b| >= {need:.4g} tau_cr^s (its "
                f"threshold {f['threshold_max']:.4g} x (1 + margin {nominal.margin:g}) of its "
                f"own tau_cr^s) above the bound level_max = {nominal.level_max:.4g}"
            )
        if nominal.T is not None:
            top = nominal.level_max * nominal.tau_s / p.tau_s
            if f["t_to_goal"](top) > nominal.T:
                raise Infeasible(
                    f"infeasible: scenario {lab} cannot reach its goal strain "
                    f"{p.gamma_goal:g} within T = {nominal.T:g} even at level_max "
                    f"({f['t_to_goal'](top):.4g} needed)"
                )


def _guess_level(probs, facts, nominal: Problem) -> float:
    """A constant level (nominal units) that keeps every margin and, with a budget, reaches
    every goal in time: a feasible start for IPOPT."""
    from scipy.optimize import brentq

    lv = max(f["level_needed"] * p.tau_s / nominal.tau_s for p, f in zip(probs, facts)) * 1.02
    lv = min(max(lv, nominal.level_min), nominal.level_max)
    if nominal.T is not None:
        for p, f in zip(probs, facts):
            own = lambda L, p=p: L * nominal.tau_s / p.tau_s  # noqa: E731
            late = lambda L, f=f, own=own: f["t_to_goal"](own(L)) - nominal.T  # noqa: E731
            if late(lv) > 0 and late(nominal.level_max) < 0:
                lv = brentq(late, lv, nominal.level_max, xtol=1e-12) * (1 + 5e-4)
    return min(lv, nominal.level_max)


def solve_robust(probs: list[Problem], labels, nominal: Problem, aggregate: str) -> dict:
    """The multi-scenario OCP (module docstring): schedule, value and solver statistics."""
    facts = [path_facts(p) for p in probs]
    check_robust_feasible(probs, labels, facts, nominal)
    K = nominal.K
    opti = ca.Opti()
    L = opti.variable(K + 1)
    Tvar = opti.variable() if nominal.T is None else nominal.T
    h = Tvar / K
    tau = L * nominal.tau_s
    lv0 = _guess_level(probs, facts, nominal)
    T0 = nominal.T if nominal.T is not None else max(
        f["t_to_goal"](lv0 * nominal.tau_s / p.tau_s) for p, f in zip(probs, facts)
    )  # fmt: skip
    Js = []
    for p in probs:
        f, z0f, tcr = _cell(p)
        F = _shooting_integrator(p, f, z0f)
        X = opti.variable(3, K + 1)
        opti.subject_to(X[:, 0] == p.a0)
        gam, work, effort = shoot(opti, F, X, h, tau)
        xs = [np.asarray(p.a0, float)]  # the guess: the constant lv0, simulated
        for _ in range(K):
            g = F(x0=xs[-1], p=[T0 / K, lv0 * nominal.tau_s, lv0 * nominal.tau_s])
            xs.append(np.array(g["xf"]).ravel())
        opti.set_initial(X, np.array(xs).T)
        for k in range(K + 1):
            opti.subject_to(tau[k] >= (1 + p.margin) * tcr(X[:, k]))
        opti.subject_to(gam >= p.gamma_goal)
        Js.append({"work": work, "effort": effort})
    peak = actuator(opti, nominal, L, h, Tvar)
    if nominal.T is None:
        opti.set_initial(Tvar, T0)
    obj = nominal.objective
    per = [{"work": j["work"], "effort": j["effort"], "time": Tvar, "peak": peak}[obj] for j in Js]
    if aggregate == "worst" and obj in ("work", "effort"):
        z = opti.variable()
        for J in per:
            opti.subject_to(z >= J)
        Jagg = z
        opti.set_initial(z, 1.0)
    else:
        Jagg = sum(per) / len(per)
    opti.minimize(Jagg + nominal.smoothness * ca.sumsqr(L[1:] - L[:-1]))
    opti.set_initial(L, np.full(K + 1, lv0))
    opti.set_initial(peak, lv0)
    sol, status, st, wall = solve_ipopt(opti)
    Tval = float(sol.value(Tvar)) if nominal.T is None else nominal.T
    return {
        "status": status,
        "iterations": int(st.get("iter_count", -1)),
        "wall_s": wall,
        "value": float(sol.value(Jagg)),
        "per_scenario": [float(sol.value(J)) for J in per],
        "T": Tval,
        "levels": np.array(sol.value(L)).ravel(),
        "times": np.linspace(0.0, Tval, K + 1),
    }


def verify_on(probs_labels, nominal: Problem, times, levels, mids: set) -> list[dict]:
    """Verify one schedule (nominal level units) on every scenario (its own level units)."""
    out = []
    for (lab, over), p in probs_labels:
        ver = verify(p, times, np.asarray(levels) * nominal.tau_s / p.tau_s)
        out.append({"label": lab, "parameters": over, "midpoint": lab in mids,
                    "verified": ver["verified"], "min_margin": ver["min_margin"],
                    "gamma_reached": ver["gamma_final"], "gamma_goal": p.gamma_goal,
                    "jammed": ver["jammed"]})  # fmt: skip
    return out


def aggregate_of(spec: dict, where: str) -> str:
    return v.choice("protocol.robust.aggregate", spec.get("aggregate", "worst"),
                    ("worst", "mean"), where)  # fmt: skip
