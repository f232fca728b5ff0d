"""``jamctl protocol``: problem, solve, baselines, verification, files."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from jamctl.errors import SolverError
from jamctl.io.progress import log
from jamctl.io.scene import Scene
from jamctl.solvers.protocol.problem import baselines, path_facts, problem_from_scene
from jamctl.solvers.protocol.transcription import solve
from jamctl.solvers.protocol.verification import verify

# --------------------------------------------------------------------------------------------
# the job: solve, verify, compare, write
# --------------------------------------------------------------------------------------------
#: Scenarios of a robust design accepted without ``force`` (each is one more OCP in the NLP).
MAX_SCENARIOS = 25


def run_protocol(
    scene: Scene, out, method: str | None = None, quiet: bool = False, force: bool = False
) -> dict:
    """``jamctl protocol``: protocol.json, protocol.csv (schedule + simulated response), PNG.
    ``force``: a robust design with more than :data:`MAX_SCENARIOS` scenarios."""

    from jamctl.io.output import write_csv, write_json

    if "robust" in scene.protocol:
        return run_robust(scene, out, method, quiet, force)
    prob, res, fallback = _solve(problem_from_scene(scene, method), solve)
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
            "fallback_from": fallback,
        },
        "start": "jammed" if prob.start_jammed else "steady",
        "direction": prob.s,
        "provenance": _provenance(scene, prob.method),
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


def _solve(prob, solve_fn, what: str = ""):
    """``solve_fn(prob)`` with the default method's fallback: when collocation fails and the
    method was not chosen (scene key or ``--method``), jamctl shoots, and says so (collocation
    failed on the unjam scene at K = 12-30 before the simple bounds became IPOPT's variable
    bounds; no bundled scene makes it fail now). A failure is an error: never a result file that
    looks like success. Returns ``(problem, result, fallback)``."""
    res = solve_fn(prob)
    fallback = None
    if (
        res["status"] != "Solve_Succeeded"
        and prob.method == "collocation"
        and not prob.method_chosen
    ):
        fallback = {"method": "collocation", "status": res["status"],
                    "iterations": res["iterations"]}  # fmt: skip
        prob = replace(prob, method="multiple-shooting")
        res = solve_fn(prob)
    if res["status"] != "Solve_Succeeded":
        before = "" if fallback is None else f"; collocation before it: {fallback['status']}"
        raise SolverError(
            f"IPOPT {res['status']} after {res['iterations']} iterations ({what}{prob.method}, "
            f"{prob.K} intervals{before}); no result written"
        )
    if fallback is not None:
        log.info(
            f"  {what}collocation ended in {fallback['status']}; multiple shooting converged "
            "(choose a method to switch this fallback off)"
        )
    return prob, res, fallback


def _plot(path, prob, res, ver, base, scene):
    from jamctl.io import plots

    title = (f"{plots.parameter_title(scene.parameters)}: {prob.objective} = "
             f"{res['value']:.5g}, verified = {ver['verified']}")  # fmt: skip
    fig = plots.protocol(
        res["times"],
        res["levels"],
        {k: b["level"] for k, b in base.items()},
        ver["t"],
        ver["rate"],
        ver["margin"],
        prob.margin,
        title,
    )
    plots.save(fig, path)


def run_robust(
    scene: Scene, out, method: str | None = None, quiet: bool = False, force: bool = False
) -> dict:
    """A ``[protocol.robust]`` design (:mod:`.robust`): the robust schedule and the nominal one,
    both verified on every scenario and midpoint; protocol.json, protocol.csv, protocol.png."""
    from jamctl.errors import InputError
    from jamctl.io.output import write_csv, write_json
    from jamctl.solvers.protocol import robust

    where = str(scene.path)
    spec = scene.protocol["robust"]
    if not isinstance(spec, dict):
        raise InputError(f"{where}: protocol.robust: must be a table")
    agg = robust.aggregate_of(spec, where)
    scen, mids = robust.scenarios(scene, spec)
    from jamctl.io import bounds

    bounds.count(where, "robust scenarios", len(scen), MAX_SCENARIOS,
                 "protocol.robust (rg, rg_range, sets)", force)  # fmt: skip
    nominal = problem_from_scene(scene, method)
    probs = [robust.scenario_problem(scene, over, method) for _, over in scen]
    labels = [lab for lab, _ in scen]
    facts = [path_facts(p) for p in probs]
    robust.check_robust_feasible(probs, labels, facts, nominal)  # before any solve
    # the nominal design first: it is reported beside the robust one and, where it serves every
    # scenario, it is the robust design's start
    nominal, nom, _ = _solve(nominal, solve, "nominal design: ")

    def design(nominal):  # the robust design in the nominal's method (and its fallback)
        ps = [replace(p, method=nominal.method) for p in probs]
        if len(ps) == 1 and robust.same_problem(ps[0], nominal):
            # one scenario that is the nominal problem: the same OCP, not solved twice
            return {**nom, "per_scenario": [nom["value"]], "start": "the nominal design (the "
                    "same problem)"}  # fmt: skip
        return robust.solve_robust(ps, labels, nominal, agg, warm=nom, facts=facts)

    used, res, fallback = _solve(nominal, design, f"robust design, {len(probs)} scenarios: ")
    m = used.method
    mprobs = [robust.scenario_problem(scene, over, m) for _, over in mids]
    pl = list(zip(scen + mids, probs + mprobs))
    mset = {lab for lab, _ in mids}
    schedules = [(res["times"], res["levels"]), (nom["times"], nom["levels"])]
    ver_r, ver_n = robust.verify_all(pl, nominal, schedules, mset)
    s = nominal.s
    result = {
        "scene": scene.name,
        "description": scene.description,
        "objective": nominal.objective,
        "aggregate": agg,
        "value": res["value"],
        "value_per_scenario": res["per_scenario"],
        "schedule": [[float(t), float(s * lv)] for t, lv in zip(res["times"], res["levels"])],
        "T": res["T"],
        "verified": all(x["verified"] for x in ver_r),
        "scenarios": ver_r,
        "nominal": {
            "value": nom["value"],
            "schedule": [[float(t), float(s * lv)] for t, lv in zip(nom["times"], nom["levels"])],
            "verified": all(x["verified"] for x in ver_n),
            "scenarios": ver_n,
        },
        "margin": nominal.margin,
        "solver": {
            "status": res["status"],
            "iterations": res["iterations"],
            "wall_s": round(res["wall_s"], 3),
            "method": m,
            "fallback_from": fallback,
            "start": res["start"],
            "intervals": nominal.K,
            "scenarios": len(probs),
            "nominal_iterations": nom["iterations"],
            "nominal_wall_s": round(nom["wall_s"], 3),
        },  # fmt: skip
        "provenance": _provenance(scene, m),
    }
    write_json(out / "protocol.json", result)
    write_csv(out / "protocol.csv", ["t_hat", "robust_tau_b_ratio", "nominal_tau_b_ratio"],
              [[float(t), float(s * a), float(s * b)]
               for t, a, b in zip(res["times"], res["levels"], nom["levels"])])  # fmt: skip
    _plot_robust(out / "protocol.png", scene, res, nom, ver_r, ver_n)
    if not quiet:
        bad = [x["label"] for x in ver_n if not x["verified"]]
        log.info(f"  robust {nominal.objective} = {res['value']:.6g} ({len(probs)} scenarios, "
                 f"{res['iterations']} iterations, {res['wall_s']:.2f} s), verified "
                 f"{result['verified']}; nominal {nom['value']:.6g} fails on: "
                 f"{', '.join(bad) or 'none'}")  # fmt: skip
    return result


def _plot_robust(path, scene, res, nom, ver_r, ver_n):
    """The robust and nominal schedules, and every scenario's smallest margin in verification,
    sorted by r_g, against the margin the design requires."""
    from jamctl.io import plots

    @plots.styled
    def draw():
        fig, ax = plots.subplots(1, 2, figsize=(11, 4.2))
        ax[0].plot(res["times"], res["levels"], "o-", ms=3, label="robust schedule")
        ax[0].plot(nom["times"], nom["levels"], "s--", ms=3, label="nominal schedule")
        shapes = sorted(x["parameters"]["rg"] for x in ver_r
                        if "rg" in x["parameters"] and not x["midpoint"])  # fmt: skip
        title = "nominal " + plots.parameter_title(scene.parameters)
        if len(shapes) > 1:
            title += rf"; scenarios $r_g$ = {shapes[0]:g}–{shapes[-1]:g} ({len(ver_r)} verified)"
        ax[0].set(xlabel=r"time $\hat t$",
                  ylabel=r"traction $|\tau_b|/\tau_{cr}^s$ (nominal shape)",
                  title=plots.wrap(title, 60))  # fmt: skip
        ax[0].legend(fontsize=8)
        order = sorted(range(len(ver_r)), key=lambda i: ver_r[i]["parameters"].get("rg", 0.0))
        x = np.arange(len(order))
        ax[1].bar(x - 0.2, [ver_r[i]["min_margin"] for i in order], 0.4, label="robust")
        ax[1].bar(x + 0.2, [ver_n[i]["min_margin"] for i in order], 0.4, label="nominal")
        ax[1].axhline(0, color="k", lw=0.6)
        m = scene.protocol.get("margin", 0.02)
        ax[1].axhline(m, color="C3", ls=":", lw=1.0, label=f"required margin {m:g}")
        labels = [ver_r[i]["label"].replace("rg=", "").replace(" (midpoint)", "*") for i in order]
        ax[1].set_xticks(x, labels, rotation=45, fontsize=7, ha="right")
        ax[1].set(xlabel=r"scenario ($r_g$; * a midpoint, verified only)",
                  ylabel=r"smallest margin $|\tau_b|/\tau_{cr} - 1$",
                  title="verification on every scenario")  # fmt: skip
        ax[1].legend(fontsize=8)
        return fig

    plots.save(draw(), path)


def _provenance(scene: Scene, method: str) -> dict:
    """The provenance block of a protocol design: the model run and every protocol setting."""
    from jamctl import provenance
    from jamctl.io.settings import ProtocolSettings
    from jamctl.solvers.protocol.transcription import IPOPT_OPTIONS

    settings = {k: v for k, v in scene.protocol.items() if k != "robust"}
    defaults = ProtocolSettings.defaults()
    ipopt = {k[6:]: v for k, v in IPOPT_OPTIONS.items() if k.startswith("ipopt.")}
    return provenance.block(
        provenance.from_parameters(scene.parameters),
        {**defaults, **settings, "method": method, "ipopt": ipopt,
         "verification": "adaptive IDAS simulation", **dict(scene.solver)},
    )  # fmt: skip
