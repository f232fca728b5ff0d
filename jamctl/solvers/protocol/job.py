"""``jamctl protocol``: problem, solve, baselines, verification, files."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from jamctl.errors import SolverError
from jamctl.io.progress import log
from jamctl.io.scene import Scene
from jamctl.solvers.protocol.problem import baselines, problem_from_scene
from jamctl.solvers.protocol.transcription import solve
from jamctl.solvers.protocol.verification import verify


# --------------------------------------------------------------------------------------------
# the job: solve, verify, compare, write
# --------------------------------------------------------------------------------------------
def run_protocol(scene: Scene, out, method: str | None = None, quiet: bool = False) -> dict:
    """``jamctl protocol``: protocol.json, protocol.csv (schedule + simulated response), PNG."""

    from jamctl.io.output import write_csv, write_json

    prob = problem_from_scene(scene, method)
    res = solve(prob)
    fallback = None
    if (
        res["status"] != "Solve_Succeeded"
        and prob.method == "collocation"
        and not prob.method_chosen
    ):
        # measured: collocation fails on the unjam scene for K = 12, 20, 30 where multiple
        # shooting converges; with the default method, jamctl then shoots (and says so)
        fallback = {"method": "collocation", "status": res["status"],
                    "iterations": res["iterations"]}  # fmt: skip
        prob = replace(prob, method="multiple-shooting")
        res = solve(prob)
    if res["status"] != "Solve_Succeeded":  # never a result file that looks like success
        before = "" if fallback is None else f"; collocation before it: {fallback['status']}"
        raise SolverError(
            f"IPOPT {res['status']} after {res['iterations']} iterations ({prob.method}, "
            f"{prob.K} intervals{before}); no result written"
        )
    if fallback is not None:
        log.info(
            f"  collocation ended in {fallback['status']}; multiple shooting converged "
            "(choose a method to switch this fallback off)"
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
            "fallback_from": fallback,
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

    title = f"{scene.name}: {prob.objective} = {res['value']:.5g}, verified = {ver['verified']}"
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
