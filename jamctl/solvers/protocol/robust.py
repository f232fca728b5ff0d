"""Robust protocol design: one traction schedule for a set of scenarios.

``[protocol.robust]``: the scenarios are shapes (``rg = [...]`` or ``rg_range = [lo, hi, K]``)
and/or parameter sets (``sets = [{mu_s = ..., psi_c = ..., normal_stress_coupling = ...}, ...]``),
each a full protocol problem of its own (:func:`.problem.problem_from_scene`), all driven by one
physical traction ``tau_b(t) = level(t) tau_cr^s`` of the nominal scene. One multi-scenario OCP
(collocation or direct multiple shooting, as the nominal design): each scenario has its own state
trajectory, keeps the margin to its own tau_cr and reaches its own goal strain; the objective is
the worst case (epigraph) or the mean over the scenarios (``aggregate``).

Before IPOPT: the largest jamming threshold of any scenario (its own strain path, exact) above
the traction bound, or a scenario that cannot reach its goal in the time budget even at the
bound, is infeasible in one line. After: every scenario is verified by the independent simulator
and so are the midpoints between neighbouring sampled shapes (``midpoints``), for the robust and
for the nominal (single-scenario) design, side by side.
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import replace

import numpy as np

from jamctl.io import validate as v
from jamctl.io.settings import Parameters, parameters_of
from jamctl.solvers.protocol.problem import Infeasible, Problem, _cell, path_facts
from jamctl.solvers.protocol.problem import problem_from_scene as _single
from jamctl.solvers.protocol.transcription import simulate_nodes, solve_scenarios
from jamctl.solvers.protocol.verification import verify
from jamctl.solvers.roots import illinois

KEYS = {"rg", "rg_range", "sets", "aggregate", "midpoints"}
#: Parameters a scenario cannot vary: each is the homogeneous cell (no layer: cells, alpha),
#: driven by one physical traction (sigma_n, the unit of every scenario's stresses).
NO_EFFECT = ("alpha", "cells", "sigma_n")


def scenarios(scene, spec: dict, table: str = "protocol.robust"
              ) -> tuple[list[tuple[str, dict]], list[tuple[str, dict]]]:  # fmt: skip
    """``(scenarios, midpoints)``: labels and parameter overrides, validated (``table``: the
    scene table ``spec`` was read from, as errors name it)."""
    where = str(scene.path)
    unknown = sorted(set(spec) - KEYS)
    if unknown:
        raise v.InputError(f"{where}: {table}.{unknown[0]}: unknown; allowed: "
                           f"{', '.join(sorted(KEYS))}")  # fmt: skip
    rgs = []
    if "rg" in spec:
        if not isinstance(spec["rg"], list) or not spec["rg"]:
            raise v.InputError(f"{where}: {table}.rg: allowed: a list of shapes")
        rgs = [v.number(f"{table}.rg[{i}]", r, v.OPEN_UNIT, where)
               for i, r in enumerate(spec["rg"])]  # fmt: skip
    if "rg_range" in spec:
        r = spec["rg_range"]
        if not (isinstance(r, list) and len(r) == 3):
            raise v.InputError(f"{where}: {table}.rg_range: allowed: [lower, upper, K]")
        lo = v.number(f"{table}.rg_range[0]", r[0], v.OPEN_UNIT, where)
        hi = v.number(f"{table}.rg_range[1]", r[1], v.OPEN_UNIT, where)
        n = v.number(f"{table}.rg_range[2]", r[2], v.Range(2, 200, integer=True), where)
        if hi <= lo:
            raise v.InputError(f"{where}: {table}.rg_range: allowed: lower < upper")
        rgs += list(np.linspace(lo, hi, int(n)))
    rgs = sorted(set(float(r) for r in rgs))
    for r in rgs:
        parameters_of({**dict(scene.parameters), "rg": r}, where, f"{table}: scenario rg = {r:.4g}")
    out = [(f"rg={r:.4g}", {"rg": r}) for r in rgs]
    sets = spec.get("sets", [])
    if not isinstance(sets, list) or not all(isinstance(s, dict) for s in sets):
        raise v.InputError(f"{where}: {table}.sets: allowed: a list of tables")
    for k, s in enumerate(sets):
        bad = sorted(set(s) - set(Parameters.defaults()))
        if bad:
            raise v.InputError(f"{where}: {table}.sets[{k}].{bad[0]}: unknown; allowed: "
                               "parameters keys")  # fmt: skip
        inert = [key for key in NO_EFFECT if key in s]
        if inert:
            raise v.InputError(f"{where}: {table}.sets[{k}].{inert[0]}: has no effect on a "
                               "scenario (the homogeneous cell under one physical traction); "
                               f"allowed: parameters keys but {', '.join(NO_EFFECT)}")  # fmt: skip
        parameters_of({**dict(scene.parameters), **s}, where, f"{table}.sets[{k}]")
        out.append((f"set {k}: " + ", ".join(f"{a}={b}" for a, b in s.items()), dict(s)))
    if not out:
        raise v.InputError(f"{where}: {table}: no scenarios; allowed: rg, rg_range, sets")
    mids = []
    if v.boolean(f"{table}.midpoints", spec.get("midpoints", True), where):
        mids = [(f"rg={0.5 * (a + b):.4g} (midpoint)", {"rg": 0.5 * (a + b)})
                for a, b in zip(rgs, rgs[1:])]  # fmt: skip
    return out, mids


def scenario_problem(scene, overrides: dict, method: str | None = None) -> Problem:
    """The protocol problem of the scene with parameter overrides (``method``: as
    :func:`.problem.problem_from_scene`)."""
    P = Parameters.from_table({**dict(scene.parameters), **overrides}, str(scene.path))
    prot = {k: val for k, val in scene.protocol.items() if k != "robust"}
    return _single(replace(scene, parameters=P, protocol=prot), method)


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
    lv = max(f["level_needed"] * p.tau_s / nominal.tau_s for p, f in zip(probs, facts)) * 1.02
    lv = min(max(lv, nominal.level_min), nominal.level_max)
    if nominal.T is not None:
        for p, f in zip(probs, facts):
            own = lambda L, p=p: L * nominal.tau_s / p.tau_s  # noqa: E731
            late = lambda L, f=f, own=own: f["t_to_goal"](own(L)) - nominal.T  # noqa: E731
            if late(lv) > 0 and late(nominal.level_max) < 0:
                lv = illinois(late, lv, nominal.level_max, xtol=1e-12) * (1 + 5e-4)
    return min(lv, nominal.level_max)


def solve_robust(probs: list[Problem], labels, nominal: Problem, aggregate: str,
                 warm: dict | None = None, facts: list | None = None) -> dict:  # fmt: skip
    """The multi-scenario OCP (module docstring): schedule, value and solver statistics.

    The start: ``warm`` (the nominal design) where its schedule keeps every scenario's margin at
    the nodes and reaches every goal (checked by the shooting integrator), else a constant level
    that does (:func:`_guess_level`). Every scenario's states start from its own simulation.
    ``facts``: the scenarios' :func:`.problem.path_facts`, if known."""
    facts = facts or [path_facts(p) for p in probs]
    check_robust_feasible(probs, labels, facts, nominal)
    K = nominal.K
    start = "constant"
    if warm is not None and _serves_all(probs, nominal, warm["T"], warm["levels"]):
        g_lv, T0, start = np.asarray(warm["levels"], float), warm["T"], "the nominal design"
    else:
        lv0 = _guess_level(probs, facts, nominal)
        g_lv = np.full(K + 1, lv0)
        T0 = nominal.T if nominal.T is not None else max(
            f["t_to_goal"](lv0 * nominal.tau_s / p.tau_s) for p, f in zip(probs, facts)
        )  # fmt: skip
    g_Xs = [simulate_nodes(p, T0, g_lv * nominal.tau_s)[0] for p in probs]
    res = solve_scenarios(probs, nominal, g_lv, T0, g_Xs, aggregate)
    res["start"] = start
    return res


def same_problem(a: Problem, b: Problem) -> bool:
    """Are two protocol problems the same OCP (every field equal)?"""
    from dataclasses import fields

    return all(np.array_equal(getattr(a, f.name), getattr(b, f.name)) for f in fields(a))


def _serves_all(probs: list[Problem], nominal: Problem, T: float, levels) -> bool:
    """Does the schedule (nominal levels) keep every scenario's margin at the nodes and reach
    its goal, by the shooting integrator, to IPOPT's tolerance (an optimum sits on its active
    constraints)?"""
    taus = np.asarray(levels, float) * nominal.tau_s * (1 + 1e-7)
    for p in probs:
        X, q = simulate_nodes(p, T, taus)
        tcr = np.array(_cell(p)[2].map(p.K + 1)(X)).ravel()
        if not (np.all(np.isfinite(X)) and q[0] >= p.gamma_goal * (1 - 1e-7)
                and np.all(taus >= (1 + p.margin) * tcr)):  # fmt: skip
            return False
    return True


#: The verification runs of :func:`verify_all`, set before its workers fork (they inherit it).
_TASKS: list = []


def _verify_task(k: int) -> dict:
    """Run ``_TASKS[k]``: one schedule (nominal level units) on one scenario (its own)."""
    (lab, over), p, nominal, times, levels, mids = _TASKS[k]
    ver = verify(p, times, np.asarray(levels) * nominal.tau_s / p.tau_s)
    return {"label": lab, "parameters": over, "midpoint": lab in mids,
            "verified": ver["verified"], "min_margin": ver["min_margin"],
            "gamma_reached": ver["gamma_final"], "gamma_goal": p.gamma_goal,
            "jammed": ver["jammed"]}  # fmt: skip


def _default_signals() -> None:
    """In a forked worker: SIGTERM ends it quietly, SIGINT is the parent's to handle (it kills
    its workers); the inherited handlers raised :class:`~jamctl.interrupt.Interrupted` in the
    worker, whose traceback reached the user's terminal when the pool ended. Then the signals
    :func:`fork_pool` blocked are let through (one that came meanwhile is handled now)."""
    import signal

    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})


@contextmanager
def fork_pool(n: int):
    """A pool of ``n`` forked workers that a signal cannot catch half-started: SIGINT and
    SIGTERM are blocked while the parent forks (the workers inherit the mask, and the pool's
    own threads, which fork any replacement) and each worker unblocks them once it has the
    default handling. Without it, a pool ended (SIGTERM) while a worker was still starting ran
    the inherited handler there: a traceback, and in about one of 60 runs of 40 pools the
    worker survived the signal and the pool's exit waited for it for ever."""
    import signal
    from multiprocessing import get_context

    sigs = {signal.SIGINT, signal.SIGTERM}
    old = signal.pthread_sigmask(signal.SIG_BLOCK, sigs)
    try:
        pool = get_context("fork").Pool(n, initializer=_default_signals)
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)
    with pool:
        yield pool


def verify_all(probs_labels, nominal: Problem, schedules, mids: set) -> list[list[dict]]:
    """Verify every schedule ``[(times, levels)]`` (nominal level units) on every scenario:
    one list of records per schedule. The runs are independent and share the cores: on Linux,
    two forked workers, each running its scenarios under every schedule (so each builds the
    integrators of its own scenarios only; threads do not help, the simulator's Python loop
    holds the GIL). Measured on the robust scene's 18 runs: 0.84-0.92 s against 1.24-1.71 s."""
    import sys

    from jamctl.solvers.sweep import cores

    global _TASKS
    # scenario-major: a worker builds the integrators of its own scenarios only
    _TASKS = [(pl, p, nominal, t, lv, mids) for pl, p in probs_labels for t, lv in schedules]
    n = len(_TASKS)
    try:
        if cores() < 2 or n < 4 or not sys.platform.startswith("linux"):
            out = [_verify_task(k) for k in range(n)]
        else:
            from jamctl import interrupt

            with fork_pool(2) as pool:
                with interrupt.children(lambda: [w.pid for w in pool._pool]):
                    out = pool.map(_verify_task, range(n), chunksize=(n + 1) // 2)
                pool.close()  # let the workers end, not the SIGTERM of the pool's exit
                pool.join()
    finally:
        _TASKS = []
    m = len(schedules)
    return [out[i::m] for i in range(m)]


def aggregate_of(spec: dict, where: str, table: str = "protocol.robust") -> str:
    """The scenarios' aggregate (``worst`` or ``mean``) of a ``table``, validated."""
    return v.choice(f"{table}.aggregate", spec.get("aggregate", "worst"), ("worst", "mean"),
                    where)  # fmt: skip
