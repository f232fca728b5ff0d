"""``jamctl protocol``: problem, solve, baselines, verification, files."""

from __future__ import annotations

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
