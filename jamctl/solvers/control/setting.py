"""A control scene read into a :class:`.loop.Setting`: settings validated, the controller's
model, the plant checked, and the open-loop designs the closed loop is compared with (and whose
strain path paces it)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from jamctl.errors import SceneError
from jamctl.io.control_settings import ControlSettings, EstimatorSettings, PlantSettings
from jamctl.io.scene import Scene, merge_table
from jamctl.solvers.control.loop import Setting
from jamctl.solvers.control.model import ControlModel


def read(scene: Scene) -> Setting:
    """Validate a ``kind = "control"`` scene (one-line errors) and design its open-loop plan."""
    where = str(scene.path)
    own = {k: x for k, x in scene.control.items() if k != "robust"}
    control = ControlSettings.from_table(
        merge_table(scene.path, "control", own, ControlSettings.defaults()), where
    )
    est = EstimatorSettings.from_table(
        merge_table(scene.path, "estimator", scene.estimator, EstimatorSettings.defaults()), where
    )
    est.check_against(control.samples, where)
    plant = PlantSettings.from_table(scene.plant, scene.parameters, where)
    view = protocol_view(scene, control)
    from jamctl.solvers.protocol.problem import problem_from_scene

    nominal = problem_from_scene(view, "multiple-shooting")
    check_plant(scene, plant, nominal, control, where)
    cm = ControlModel(nominal, est.estimate, est.measure, control.shooting_steps)
    st = Setting(scene=scene, control=control, estimator=est, plant=plant, cm=cm, plan={})
    from jamctl.solvers.protocol.problem import Infeasible

    try:
        st.plan = open_loop_design(st, nominal)
    except Infeasible as e:  # the plan paces the closed loop: without one there is no run
        raise Infeasible(f"{where}: control: the open-loop design on the model is {e}") from None
    if "robust" in scene.control:
        st.robust_plan = robust_design(st, view, nominal, scene.control["robust"])
    return st


def protocol_view(scene: Scene, control: ControlSettings, robust: dict | None = None) -> Scene:
    """The control scene as the protocol scene of its open-loop design: the same goal, time,
    bounds, margin and objective on one interval per sample, by multiple shooting with the
    controller's RK4 steps (so that the closed loop with the true state and no mismatch can
    reproduce it to solver tolerance)."""
    keys = ("start", "goal_strain", "final_time", "level_min", "level_max", "rate_max",
            "margin", "objective", "shooting_steps")  # fmt: skip
    table = {k: control[k] for k in keys}
    table.update(intervals=control.samples, method="multiple-shooting")
    if robust is not None:
        table["robust"] = robust
    return replace(scene, kind="protocol", protocol=table)


def plant_facts(scene: Scene, plant: PlantSettings, control: ControlSettings,
                tau_s_model: float) -> dict:  # fmt: skip
    """What the plant's own strain path says before any run (:func:`.problem.path_facts` of
    its homogeneous protocol problem, ``level_max`` converted to its units): the largest
    threshold on the way to the goal (``threshold_max``, units of its tau_cr^s, and
    ``threshold_sigma_n``) and the fastest reversal at level_max (``T_fastest``)."""
    from jamctl.solvers.protocol.problem import path_facts, problem_from_scene

    view = protocol_view(replace(scene, parameters=plant.parameters), control)
    prob = problem_from_scene(view, "multiple-shooting")
    top = control.level_max * tau_s_model / prob.tau_s
    facts = path_facts(replace(prob, level_max=top))
    return {**facts, "threshold_sigma_n": facts["threshold_max"] * prob.tau_s}


def check_plant(scene, plant: PlantSettings, nominal, control: ControlSettings,
                where: str) -> None:  # fmt: skip
    """A plant that jams at level_max on its own reversal path cannot be kept flowing, one
    whose fastest reversal (level_max throughout) is slower than final_time cannot reach the
    goal, and one whose fastest reversal ends within one sample leaves the loop nothing to
    control (and its runs would shear it by orders of magnitude more than the goal): all are
    refused before any run."""
    facts = plant_facts(scene, plant, control, nominal.tau_s)
    thr = facts["threshold_sigma_n"]
    if control.level_max * nominal.tau_s <= thr:
        raise SceneError(
            f"{where}: plant: it cannot flow at control.level_max = {control.level_max:g}: its "
            f"jamming threshold along the reversal reaches {thr / nominal.tau_s:.4g} (units of "
            f"the model's tau_cr^s); allowed: a plant whose threshold stays below level_max"
        )
    if facts["T_fastest"] > control.final_time:
        raise SceneError(
            f"{where}: plant: it cannot reach control.goal_strain = {control.goal_strain:g} by "
            f"control.final_time = {control.final_time:g}: at level_max throughout it takes "
            f"t_hat = {facts['T_fastest']:.4g}; allowed: a later final_time, a smaller goal "
            "or a higher level_max"
        )
    if facts["T_fastest"] < control.sample:
        raise SceneError(
            f"{where}: plant: it reaches control.goal_strain = {control.goal_strain:g} at "
            f"level_max in t_hat = {facts['T_fastest']:.3g}, within one control.sample = "
            f"{control.sample:g}: the loop would have nothing to control; allowed: a plant "
            "whose reversal takes longer than one sample (e.g. a larger mu_1), or a shorter "
            "sample"
        )


def _with_strain(st: Setting, times, levels) -> dict:
    """A schedule (uniform nodes) and the model's strain at its nodes (the shooting
    integrator of the nominal problem: the controller's RK4 interval)."""
    from jamctl.solvers.protocol.transcription import simulate_nodes

    base = st.cm.base
    _, Q = simulate_nodes(base, float(times[-1]), np.asarray(levels) * base.tau_s, True)
    return {"times": np.asarray(times, float), "levels": np.asarray(levels, float),
            "gamma": Q[0]}  # fmt: skip


def open_loop_design(st: Setting, nominal) -> dict:
    """The nominal open-loop design (the protocol OCP on the controller's model)."""
    from jamctl.solvers.protocol.job import _solve
    from jamctl.solvers.protocol.transcription import solve

    _, res, _ = _solve(nominal, solve, "open-loop design: ")
    out = _with_strain(st, res["times"], res["levels"])
    out.update(value=res["value"], iterations=res["iterations"], wall_s=res["wall_s"],
               X=res["X"], T=res["T"])  # fmt: skip
    return out


def robust_design(st: Setting, view: Scene, nominal, spec) -> dict:
    """The robust open-loop design over ``[control.robust]`` (as ``[protocol.robust]``)."""
    from jamctl.errors import InputError
    from jamctl.solvers.protocol import robust
    from jamctl.solvers.protocol.job import _solve
    from jamctl.solvers.protocol.problem import path_facts

    where = str(view.path)
    if not isinstance(spec, dict):
        raise InputError(f"{where}: control.robust: must be a table")
    agg = robust.aggregate_of(spec, where, "control.robust")
    scen, _ = robust.scenarios(view, spec, "control.robust")
    probs = [robust.scenario_problem(view, over, "multiple-shooting") for _, over in scen]
    labels = [lab for lab, _ in scen]
    facts = [path_facts(p) for p in probs]
    robust.check_robust_feasible(probs, labels, facts, nominal)
    warm = {"levels": st.plan["levels"], "X": st.plan["X"], "T": st.plan["T"]}

    def design(nom):
        return robust.solve_robust(probs, labels, nom, agg, warm=warm, facts=facts)

    _, res, _ = _solve(nominal, design, f"robust open-loop design, {len(probs)} scenarios: ")
    out = _with_strain(st, res["times"], res["levels"])
    out.update(value=res["value"], iterations=res["iterations"], wall_s=res["wall_s"],
               scenarios=labels)  # fmt: skip
    return out
