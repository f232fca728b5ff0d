"""Protocol problem: the scene's ``[protocol]`` table as a :class:`Problem`, and what is
known before any solve (strain space): the orientation path, the jamming threshold along it,
the fastest and the constant baselines, infeasibility."""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import lru_cache

import casadi as ca
import numpy as np

from jamctl.discretise import layer as dae
from jamctl.integrators import failing_as, integrator
from jamctl.io.scene import Scene, SceneError, merge_table
from jamctl.io.settings import ProtocolSettings
from jamctl.model import equations as model
from jamctl.model import strain
from jamctl.solvers.critical import Reversal
from jamctl.solvers.roots import illinois

DEFAULTS = ProtocolSettings.defaults()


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
    shooting: str = "rk4"  # multiple shooting's interval integrator: "rk4" or "cvodes"
    shooting_steps: int = 4  # RK4 steps per control interval
    level_start: float | None = None  # the actuator's level at t = 0+ (None: free)
    jam_criterion: str = "margin"  # of the verification runs (the scene's solver settings)
    jam_margin: float = 1e-6
    jam_rate_fraction: float = 1e-3
    method_chosen: bool = False  # the method was asked for (scene key or --method): no fallback
    shape: tuple = model.DEFAULT_SHAPE  # Eq. (5) shape vector


# --------------------------------------------------------------------------------------------
# problem set-up and the facts known before the solve (strain space)
# --------------------------------------------------------------------------------------------
def problem_from_scene(scene: Scene, method: str | None = None) -> Problem:
    own = {k: val for k, val in scene.protocol.items() if k != "robust"}  # robust.py has it
    table = merge_table(scene.path, "protocol", own, DEFAULTS)
    if method:
        table["method"] = method
    spec = ProtocolSettings.from_table(table, str(scene.path))  # the one validation path
    key = lambda k: f"{scene.path}: protocol.{k}"
    uses = {"start_level": "jammed", "start_run": "run", "start_case": "run"}
    for k, start in uses.items():  # an option the scene ignores is refused
        if k in (scene.protocol or {}) and spec["start"] != start:
            raise SceneError(f'{key(k)}: applies with start = "{start}" only; this scene has '
                             f'start = "{spec["start"]}", which ignores it')  # fmt: skip
    if "T_max" in (scene.protocol or {}) and spec.T is not None:
        raise SceneError(f'{key("T_max")}: applies with final_time = "free" only; this scene '
                         f"has final_time = {spec.T:g}, which ignores it")  # fmt: skip
    if "goal_strain" in (scene.protocol or {}) and spec["goal_orientation_tol"] is not None:
        raise SceneError(f"{key('goal_strain')}: given with goal_orientation_tol, which replaces "
                         "it; allowed: one of the two")  # fmt: skip
    T, ls = spec.T, spec.level_start
    P = scene.parameters
    rg, mu_s, coupling = P["rg"], P["mu_s"], P["normal_stress_coupling"]
    shape = tuple(P.shape_vector())
    a_pre = strain.steady_state(rg, -1.0, shape=shape)
    tau_s = strain.critical_shear(a_pre, -1.0, rg, mu_s, coupling, shape=shape)
    if spec["start"] == "steady":
        a0, s, jammed = a_pre, 1.0, False
    elif spec["start"] == "run":
        a0, start_level = _state_from_run(scene, spec, key)
        spec = replace(spec, start_level=start_level)
        s, jammed = -1.0, True
    else:
        # the state a reversal at start_level jammed in (gamma_cr, strain space); the protocol
        # then reverses again (direction -1), as the Letter's second reversal
        R = Reversal(rg, mu_s, coupling, shape=shape)
        g = R.gamma_cr(spec["start_level"])
        if g is None:
            raise SceneError(
                f"{key('start_level')}: {spec['start_level']} does not jam "
                f"(tau_cr^max/tau_cr^s = {R.extrema(minimum=False)['tau_cr_max_ratio']:.4f})"
            )
        a0, s, jammed = R.state(g), -1.0, True
    if spec["direction"] is not None:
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
        shape,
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
        gamma_goal=_goal_strain(spec, rg, mu_s, coupling, a0, s, key, shape),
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
        shooting=spec["shooting"],
        shooting_steps=spec["shooting_steps"],
        level_start=ls,
        jam_criterion=scene.solver["jam_criterion"],
        jam_margin=scene.solver["jam_margin"],
        jam_rate_fraction=scene.solver["jam_rate_fraction"],
        method_chosen=method is not None or "method" in scene.protocol,
        shape=shape,
    )


def _state_from_run(scene: Scene, spec: ProtocolSettings, key) -> tuple[np.ndarray, float]:
    """The jammed orientation a homogeneous ``jamctl run`` left (``summary.json`` of that run,
    case ``start_case``) and that case's level (the protocol's ``start_level``)."""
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
    if not path.is_file() or path.stat().st_size > 64 * 2**20:
        raise SceneError(f"{key('start_run')}: {path}: allowed: the summary.json (a regular "
                         "file) of an earlier jamctl run")  # fmt: skip
    try:
        summ = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as e:
        raise SceneError(f"{key('start_run')}: cannot read {path} ({e})") from None
    ok = isinstance(summ, dict) and isinstance(summ.get("cases"), list)
    if not ok or not all(isinstance(c, dict) for c in summ["cases"]):
        raise SceneError(f"{key('start_run')}: {path}: not a simulation summary (no cases)")
    if not isinstance(summ.get("parameters"), dict):
        raise SceneError(f"{key('start_run')}: {path}: not a simulation summary (no parameters)")
    cases = {str(c.get("label")): c for c in summ["cases"]}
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
    from jamctl.io.settings import _tensor

    A = np.array(
        _tensor(f"case {spec['start_case']}: A_at_jam", case["A_at_jam"], str(path)), float
    )
    if abs(A[0, 2]) > 1e-12 or abs(A[1, 2]) > 1e-12:
        raise SceneError(
            f"{key('start_run')}: the protocol is planar; the jammed state has "
            "out-of-plane components"
        )
    for k in RUN_MODEL_KEYS:  # the jammed orientation is that of the run's model
        if k in summ["parameters"] and summ["parameters"][k] != scene.parameters[k]:
            raise SceneError(
                f"{key('start_run')}: that run has {k} = {summ['parameters'].get(k)}, this "
                f"scene {k} = {scene.parameters[k]}; allowed: a run of the same model (the "
                f"keys that decide where it jams: {', '.join(RUN_MODEL_KEYS)})"
            )
    from jamctl.io import validate as v

    level = v.number("tau_b_ratio", case.get("tau_b_ratio"), v.POSITIVE, str(path))
    return np.array([A[0, 0], A[1, 1], A[0, 1]]), float(level)


#: The parameters that decide where a reversal jams (the orientation path and tau_cr of
#: Eq. 7): a protocol started from an earlier run's jam must share them (mu_1, beta and
#: H_over_d set only how fast it gets there).
RUN_MODEL_KEYS = ("rg", "mu_s", "normal_stress_coupling", "lambda_k", "psi_c", "psi_k",
                  "eta_c", "eta_k", "lam", "psi", "eta", "rate_magnitude")  # fmt: skip


def _goal_strain(spec, rg, mu_s, coupling, a0, s, key, shape) -> float:
    """The goal as a strain. An orientation goal (|A - A_s| <= tol, A_s the steady state in the
    protocol direction) is converted exactly: A(gamma) does not depend on the protocol, so the
    goal is the strain after which the path stays within tol."""
    tol = spec["goal_orientation_tol"]
    if tol is None:
        return float(spec["goal_strain"])
    a_s = strain.steady_state(rg, s, shape=shape)
    gam, X = strain.trajectory(a0, s, 60.0, rg, mu_s, coupling, npts=6000, shape=shape)
    dist = np.max(np.abs(X - a_s), axis=1)
    outside = np.nonzero(dist > tol)[0]
    if len(outside) and outside[-1] == len(gam) - 1:
        raise SceneError(f"{key('goal_orientation_tol')}: not reached within a strain of 60")
    return float(gam[outside[-1] + 1]) if len(outside) else 0.0


def _cell(prob: Problem):
    """Symbolic per-time DAE of the protocol: (a, z, tau) -> ode, alg, [gamma_dot, tau*omega];
    built once per model (a robust design asks for each scenario's four times)."""
    return _cell_of(prob.rg, prob.s, tuple(prob.shape), prob.mu_s, prob.mu_1, prob.H_over_d,
                    bool(prob.coupling), prob.beta)  # fmt: skip


@lru_cache(maxsize=128)
def _cell_of(rg, s, shape, mu_s, mu_1, H_over_d, coupling, beta):
    """:func:`_cell` of one model (its physics only)."""
    a = ca.SX.sym("a", 3)
    z = ca.SX.sym("z", 2)
    tau = ca.SX.sym("tau")
    adot, alg, q, tcr, z0 = cell_expressions(a, z, tau, s, rg, shape, mu_s, mu_1, H_over_d,
                                             coupling, beta)  # fmt: skip
    f = ca.Function("f", [a, z, tau], [adot, alg, q])
    return f, ca.Function("z0", [a, tau], [z0]), ca.Function("tau_cr", [a], [tcr])


def cell_expressions(a, z, tau, s, rg, shape, mu_s, mu_1, H_over_d, coupling, beta):
    """The homogeneous planar cell at traction ``tau`` (sigma_n units, direction ``s``), with
    algebraic variables ``z = (p, u)``: ``(adot, alg, [gamma_dot, tau gamma_dot, tau^2], tau_cr,
    z0)`` where ``z0`` is the closed-form ``(p, u)`` of a flowing cell (Eqs. 2, 6, 7 and
    sigma_yy = -sigma_n). The parameters may be numbers or CasADi symbols (an estimator's)."""
    cpl = 1.0 if coupling is True else (0.0 if coupling is False else coupling)
    om, adot, alg = dae.cell_equations(
        a, z[0], z[1], tau, s, 1.0, model.shape_functions(rg, shape), mu_s, mu_1, H_over_d,
        cpl, "planar", beta,
    )  # fmt: skip
    tcr = model.critical_shear(a, s, rg, mu_s, cpl, "planar", shape)
    p = model.flowing_pressure(tau, a, s, rg, cpl, "planar", shape)
    u = model.flowing_excess_friction(tau, p, a, rg, mu_s, mu_1, shape)
    return adot, alg, ca.vertcat(om, tau * om, tau**2), tcr, ca.vertcat(p, u)


def path_facts(prob: Problem) -> dict:
    """Threshold along the (protocol-independent) strain path and the fastest reversal.

    The largest tau_cr on [0, gamma_goal] is found exactly (the Newton root of dtau_cr/dgamma of
    :mod:`jamctl.critical`, or an end point); the time to the goal at a constant level is the
    integral of d gamma / omega(A(gamma)), integrated with the path by CVODES.
    """
    R = Reversal(prob.rg, prob.mu_s, prob.coupling, s=prob.s, a0=prob.a0, shape=prob.shape)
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
        hint = (" (with normal_stress_coupling the path may leave the positive pressures: "
                "lower protocol.level_max)") if prob.coupling else ""  # fmt: skip
        with failing_as(f"protocol: the time to the goal strain {prob.gamma_goal:g} at the "
                        f"constant level {level:g} (rg={prob.rg:g}) could not be integrated",
                        hint):  # fmt: skip
            return float(T_of(x0=prob.a0, p=level * prob.tau_s)["qf"])

    facts["t_to_goal"] = t_to_goal
    # fastest reversal: level_max throughout (a lower bound when the start level is fixed and
    # the rate is bounded: then the check is left to the solver)
    facts["T_fastest"] = t_to_goal(prob.level_max)
    return facts


def _time_to_goal_function(prob: Problem) -> ca.Function:
    """CVODES ``(x0 = a0, p = tau) -> qf = t(gamma_goal)``: dA/dgamma = A_dot/omega, dt/dgamma =
    1/omega. Called directly, not inside an MX function, which would print its inputs where
    the integration fails (e.g. where a path leaves the positive pressures)."""
    f, z0f, _ = _cell(prob)
    a = ca.SX.sym("a", 3)
    tau = ca.SX.sym("tau")
    adot, _, qd = f(a, z0f(a, tau), tau)
    om = qd[0]
    ode = {"x": a, "p": tau, "ode": prob.gamma_goal * adot / om, "quad": prob.gamma_goal / om}
    # no NaN warning per step where a path leaves the positive pressures (one error instead)
    return integrator("t_goal", "cvodes", ode, rtol=1e-11, atol=1e-13, show_eval_warnings=False)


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
    completes the reversal exactly at T (fixed-T problems; it may violate the margin). With a
    margin of 0 there is no just-safe constant: at the threshold itself the flow stops at the
    threshold's peak and never reaches the goal."""
    out = {}
    lv = max(facts["level_needed"], prob.level_min)
    T = facts["t_to_goal"](lv) if lv <= prob.level_max else np.inf
    if np.isfinite(T):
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
            L = lo if f(lo) <= 0 else illinois(f, lo, prob.level_max, xtol=1e-12)
            out["constant_on_time"] = {
                "level": L,
                "T": prob.T,
                "value": _objective_constant(prob, L, prob.T),
                "respects_margin": bool(L >= facts["level_needed"]),
            }
    return out
