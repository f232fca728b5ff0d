"""``jamctl control``: the closed loop on the scene's plant (control.json, control.csv,
control.png), the open-loop designs on the same plant beside it, ``--plants N`` drawn from the
plant's spread, and ``--codegen``."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from jamctl.errors import InputError, SolverError
from jamctl.io.progress import log
from jamctl.io.scene import Scene
from jamctl.solvers.control import setting as settings
from jamctl.solvers.control.codegen import codegen_options, compiler
from jamctl.solvers.control.loop import Setting, run_closed_loop, run_open_loop

#: Plants accepted without ``force`` (each is a closed loop of one NLP solve per sample).
MAX_PLANTS = 200
#: Largest difference of a move with generated code from the interpreted one.
CODEGEN_TOL = 1e-8


def run_control(scene: Scene, out, plants: int | None = None, codegen: bool = False,
                executor: str = "serial", workers: int | None = None,
                scheduler: str | None = None, quiet: bool = False,
                force: bool = False) -> dict:  # fmt: skip
    """The closed loop of a ``kind = "control"`` scene and its comparison (files in ``out``)."""
    from jamctl.io.output import write_csv, write_json

    st = settings.read(scene)
    plant_draws = plants_to_run(st, plants, force) if plants else None  # checked before any solve
    res = run_closed_loop(st, quiet=quiet)
    comparison = {"nominal": _brief(run_open_loop(st, st.plan))}
    if st.robust_plan is not None:
        comparison["robust"] = _brief(run_open_loop(st, st.robust_plan))
    result = {
        "scene": scene.name,
        "description": scene.description,
        "steps": res["steps"],
        "summary": res["summary"],
        "comparison": comparison,
        "open_loop": _plans(st),
        "provenance": provenance(st),
    }
    if not quiet:
        s = res["summary"]
        log.info(f"  closed loop ({st.estimator.kind}): jammed {s['jammed']}, goal reached "
                 f"{s['goal_reached']} (gamma {s['gamma_final']:.4g}), work {s['work']:.5g}, "
                 f"min true margin {s['min_true_margin']:.4f}; open loop: "
                 + ", ".join(f"{k} jammed {c['jammed']}, goal {c['goal_reached']}"
                             for k, c in comparison.items()))  # fmt: skip
    if codegen:
        result["codegen"] = _codegen(st, res, quiet)
    if plants:
        result["plants"] = run_plants(st, plant_draws, executor, workers, scheduler, quiet)
        write_csv(out / "plants.csv", *_plants_table(result["plants"]))
        if not quiet:
            summ = result["plants"]["summary"]
            log.info(f"  {plants} plants ({summ['goal_reachable']} can reach the goal): "
                     + "; ".join(f"{k.replace('_', ' ')} jammed {v['jammed']}, goal "
                                 f"{v['goal_reached']}, median work {v['median_work']:.4g}"
                                 for k, v in summ.items() if isinstance(v, dict)
                                 and "jammed" in v))  # fmt: skip
            for key, who in (
                ("A_p_max_error", st.estimator.kind),
                ("ekf_A_p_max_error", "EKF beside it"),
            ):
                e = summ["estimation"][key]
                if e is not None:
                    log.info(f"  A_p error after the window ({who}): median {e['median']:.3g}, "
                             f"largest {e['largest']:.3g}, within 0.01 on {e['within_0.01']} "
                             f"of {e['plants']}")  # fmt: skip
    write_json(out / "control.json", result)
    write_csv(out / "control.csv", *steps_table(res["steps"]))
    from jamctl.io import plots

    plots.save(plots.control(res["steps"], st.control.margin, title(st)), out / "control.png")
    return result


def _brief(rec: dict) -> dict:
    keys = (
        "jammed",
        "goal_reached",
        "work",
        "min_true_margin",
        "gamma_final",
        "t_jam",
        "max_jammed_fraction",
        "t_first_cell_jam",
    )
    return {k: rec[k] for k in keys}


def _plans(st: Setting) -> dict:
    out = {}
    for name, plan in (("nominal", st.plan), ("robust", st.robust_plan)):
        if plan is not None:
            out[name] = {
                "schedule": [[float(t), float(lv)] for t, lv in zip(plan["times"], plan["levels"])],
                "value_on_model": plan["value"],
                "iterations": plan["iterations"],
                **({"scenarios": plan["scenarios"]} if "scenarios" in plan else {}),
            }
    return out


def title(st: Setting) -> str:
    """The figure's title, from the parameters run: the model, the plant's differences."""
    from jamctl.io import plots

    P = st.plant.parameters
    same = all(P[k] == st.scene.parameters[k] for k in P)
    plant = "as the model" if same else plots.parameter_title(P)
    est = {"mhe": "moving-horizon estimate", "ekf": "extended Kalman filter",
           "none": "true state"}[st.estimator.kind]  # fmt: skip
    return (f"model {plots.parameter_title(st.scene.parameters)}; plant ({st.plant.model}): "
            f"{plant}, {100 * st.plant.noise:g} % noise; {est}")  # fmt: skip


STEP_COLUMNS = ("t_hat", "tau_b", "level", "rate_measured", "rate_estimated", "rate_true",
                "gamma_measured", "gamma_estimated", "gamma_true", "A_p_estimated", "A_p_true",
                "margin_estimated", "margin_true", "back_off")  # fmt: skip


def steps_table(steps: list[dict]):
    """``control.csv``: one row per sample (solve statistics flattened)."""
    extra = sorted({k for r in steps for k in r if k.endswith("_estimated")} - set(STEP_COLUMNS))
    cols = [*STEP_COLUMNS, *extra, "A_p_ekf", "controller_status", "controller_fallback",
            "controller_solve_s", "controller_iterations", "estimator_status",
            "estimator_solve_s", "estimator_iterations", "decision_s",
            "plant_simulate_s"]  # fmt: skip
    rows = []
    for r in steps:
        flat = {**r, **{f"controller_{k}": x for k, x in r["controller"].items()},
                **{f"estimator_{k}": x for k, x in r["estimator"].items()},
                **r.get("timing", {}),
                **{f"plant_{k}": x for k, x in r.get("plant", {}).items()}}  # fmt: skip
        rows.append(["" if flat.get(c) is None else flat[c] for c in cols])
    return cols, rows


def provenance(st: Setting) -> dict:
    """Versions, the controller's model, the plant and every setting used."""
    from jamctl import provenance as prov
    from jamctl.solvers.control.controller import SQP_OPTIONS, solver_options

    P = st.plant.parameters
    plant = {"model": st.plant.model, "noise": st.plant.noise, "seed": st.plant.seed,
             "reltol": st.plant.reltol, "parameters": prov.from_parameters(P),
             "initial": dict(st.plant.initial), "spread": st.plant.spread}  # fmt: skip
    ipopt = {k[6:]: x for k, x in solver_options().items() if k.startswith("ipopt.")}
    sqp = {k: x for k, x in SQP_OPTIONS.items() if not k.startswith("print")}
    mhe = ("Levenberg-Marquardt (MINPACK lmder through scipy leastsq; least_squares 'trf' with "
           "bounds where its solution leaves them), tolerances 1e-10")  # fmt: skip
    return prov.block(
        prov.from_parameters(st.scene.parameters),
        {"control": dict(st.control), "estimator": dict(st.estimator), "plant": plant,
         "controller_solver": {"sqp": sqp, "ipopt": ipopt}, "mhe_solver": mhe,
         "controller_model": "homogeneous planar cell, RK4 multiple shooting",
         **dict(st.scene.solver)},
    )  # fmt: skip


# --------------------------------------------------------------------------------------------
# many plants from the spread
# --------------------------------------------------------------------------------------------
def draws(st: Setting, n: int) -> list[dict]:
    """``n`` parameter sets from ``[plant.spread]`` (seeded by plant.seed): uniform in its
    ranges and, with ``calibration``, normal from that fit's values and covariance, redrawn
    where a draw leaves the admissible set."""
    from jamctl.io.settings import Parameters

    spread, where = dict(st.plant.spread), str(st.scene.path)
    if not spread:
        raise InputError(f"{where}: plant.spread: --plants needs a [plant.spread] table of "
                         "ranges (e.g. rg = [0.45, 0.75]) or a calibration")  # fmt: skip
    fit = spread.pop("calibration", None)
    unc = None
    if fit is not None:
        from pathlib import Path

        from jamctl.solvers.uncertainty import load

        path = Path(fit) if Path(fit).is_absolute() else st.scene.path.parent / fit
        key = f"{where}: plant.spread.calibration"
        if not path.is_file():
            raise InputError(f"{key}: {fit!r}: no such file ({path}); allowed: the path of a "
                             "calibration.json, relative to the scene")  # fmt: skip
        try:
            unc = load(path)
        except InputError as e:
            raise InputError(f"{key}: {e}") from None
    rng = np.random.default_rng(st.plant.seed)
    out = []
    for _ in range(n):
        for _attempt in range(100):
            d = {k: float(rng.uniform(lo, hi)) for k, (lo, hi) in spread.items()}
            if unc is not None:
                d.update(zip(unc.names, map(float, rng.multivariate_normal(unc.mean, unc.cov))))
            try:
                Parameters.from_table({**st.plant.parameters.to_dict(), **d}, where)
                break
            except InputError:
                continue
        else:
            raise InputError(f"{where}: plant.spread: 100 draws in a row left the admissible "
                             "set; allowed: a spread mostly inside it")  # fmt: skip
        out.append(d)
    return out


def plants_to_run(st: Setting, n: int, force: bool) -> list[dict]:
    """The ``n`` plants (:func:`draws`), with the work bound checked, and each draw's fastest
    reversal (level_max throughout, its own strain path) checked to take longer than one sample
    (a faster plant leaves the loop nothing to control, and its runs shear it for hours):
    refused before any run. Each is ``{"parameters", "goal_reachable"}``: whether that fastest
    reversal reaches the goal by final_time at all."""
    from jamctl.io import bounds

    bounds.count(str(st.scene.path), "plants", n, MAX_PLANTS, "--plants", force)
    out = []
    for k, values in enumerate(draws(st, n)):
        plant = st.plant.with_parameters(values, f"{st.scene.path}: plant draw {k}")
        fast = settings.plant_facts(st.scene, plant, st.control, st.cm.base.tau_s)["T_fastest"]
        if fast < st.control.sample:
            drawn = ", ".join(f"{name} = {v:.4g}" for name, v in values.items())
            raise InputError(
                f"{st.scene.path}: plant.spread: draw {k} ({drawn}) reaches the goal at "
                f"level_max in t_hat = {fast:.3g}, within one control.sample = "
                f"{st.control.sample:g}; allowed: ranges whose plants all take longer than one "
                "sample (e.g. a larger mu_1), or a shorter sample"
            )
        out.append({"parameters": values, "goal_reachable": bool(fast <= st.control.final_time)})
    return out


def run_plants(st: Setting, plant_draws: list[dict], executor: str, workers, scheduler,
               quiet: bool) -> dict:  # fmt: skip
    """Closed loop, open-loop nominal and robust on the plants ``plant_draws``
    (:func:`plants_to_run`): each plant's record and the counts per strategy."""
    from jamctl.solvers.sweep import run_sweep

    n = len(plant_draws)
    items = [(st.scene, k, d["parameters"], d["goal_reachable"]) for k, d in
             enumerate(plant_draws)]  # fmt: skip
    recs = run_sweep(_plants_chunk, items, executor, scheduler, workers, chunk=1,
                     label="plants", quiet=quiet)  # fmt: skip
    strategies = ["closed_loop", "nominal"] + (["robust"] if st.robust_plan is not None else [])
    summary = {}
    for name in strategies:
        rs = [r[name] for r in recs]
        flowing = [r["work"] for r in rs if not r["jammed"] and r["goal_reached"]]
        summary[name] = {
            "jammed": sum(r["jammed"] for r in rs),
            "goal_reached": sum(r["goal_reached"] for r in rs),
            "goal_reached_where_reachable": sum(
                r[name]["goal_reached"] for r in recs if r["goal_reachable"]
            ),
            "median_work": float(np.median([r["work"] for r in rs])),
            "median_work_flowing": float(np.median(flowing)) if flowing else None,
        }
    both = [r for r in recs if all(not r[s]["jammed"] and r[s]["goal_reached"]
                                   for s in ("closed_loop", "robust") if s in r)]  # fmt: skip
    if st.robust_plan is not None and both:
        summary["closed_loop_vs_robust_on_common_plants"] = {
            "plants": len(both),
            "median_work_closed_loop": float(np.median([r["closed_loop"]["work"] for r in both])),
            "median_work_robust": float(np.median([r["robust"]["work"] for r in both])),
        }
    summary["goal_reachable"] = sum(r["goal_reachable"] for r in recs)
    summary["estimation"] = _estimation_summary([r["closed_loop"] for r in recs])
    return {"n": n, "summary": summary, "records": recs}


def _estimation_summary(closed: list[dict]) -> dict:
    """The estimator's largest A_p error after the window fills, over the plants: median,
    largest and how many within 0.01, for the estimator and for the EKF beside it (None where
    there is none: the EKF itself, or the true state)."""
    out = {}
    for key in ("A_p_max_error", "ekf_A_p_max_error"):
        errs = [c[key] for c in closed if c.get(key) is not None]
        out[key] = {"median": float(np.median(errs)), "largest": float(max(errs)),
                    "within_0.01": sum(e <= 0.01 for e in errs), "plants": len(errs)} \
            if errs else None  # fmt: skip
    return out


_SETTINGS: dict = {}


def _plants_chunk(items: list) -> list[dict]:
    """Module-level (picklable) work of one chunk of plants: the scene's setting is built once
    per process."""
    out = []
    for scene, k, values, reachable in items:
        key = (str(scene.path), repr(scene.control), repr(scene.plant),
               repr(scene.estimator), repr(dict(scene.parameters)))  # fmt: skip
        st = _SETTINGS.get(key)
        if st is None:
            st = _SETTINGS[key] = settings.read(scene)
        where = f"{scene.path}: plant draw {k}"
        plant = replace(st.plant.with_parameters(values, where), seed=st.plant.seed + 1 + k)
        cl = run_closed_loop(st, plant)["summary"]
        rec = {"plant": k, "parameters": values, "goal_reachable": reachable,
               "closed_loop": {**_brief(cl), "fallbacks": cl["fallbacks"],
                               "rescues": cl["rescues"],
                               "A_p_max_error": cl["estimation_error"]["A_p_max_after_window"],
                               "ekf_A_p_max_error":
                                   cl["estimation_error"]["ekf_A_p_max_after_window"],
                               "per_step_median_s": cl["solve_s"]["per_step_median"]},
               "nominal": _brief(run_open_loop(st, st.plan, plant))}  # fmt: skip
        if st.robust_plan is not None:
            rec["robust"] = _brief(run_open_loop(st, st.robust_plan, plant))
        out.append(rec)
    return out


#: The closed loop's own columns of plants.csv, after the four every strategy has.
_CLOSED_LOOP_ONLY = ("fallbacks", "rescues", "A_p_max_error", "ekf_A_p_max_error")


def _plants_table(plants: dict):
    """plants.csv: one row per plant, its drawn parameters, whether its goal is reachable at
    all, and per strategy what it did (the closed loop also its fallbacks, rescues, and A_p
    errors of its estimator and of the EKF beside it)."""
    recs = plants["records"]
    names = list(recs[0]["parameters"])
    strategies = [s for s in ("closed_loop", "nominal", "robust") if s in recs[0]]

    def keys(s):
        base = ("jammed", "goal_reached", "work", "min_true_margin")
        return base + _CLOSED_LOOP_ONLY if s == "closed_loop" else base

    cols = ["plant", *names, "goal_reachable"] + [f"{s}_{k}" for s in strategies for k in keys(s)]
    rows = [[r["plant"], *(r["parameters"][n] for n in names), r["goal_reachable"]]
            + [r[s][k] for s in strategies for k in keys(s)] for r in recs]  # fmt: skip
    return cols, rows


# --------------------------------------------------------------------------------------------
# generated code
# --------------------------------------------------------------------------------------------
def generated(st: Setting, what: str = "--codegen") -> tuple[Setting, str]:
    """``st`` with its NLPs and filter steps to be built as compiled C (the scene's
    ``control.codegen_flags``) on first use, and the compiler; a one-line error without one."""
    cc = compiler()
    if cc is None:
        raise InputError(f"{what}: no C compiler found (cc, gcc or clang on PATH); allowed: "
                         "run without --codegen, or install one")  # fmt: skip
    gen = replace(st, nmpc=None, mhe=None, filters=None,
                  codegen=codegen_options(cc, st.control.codegen_flags))  # fmt: skip
    return gen, cc


def _codegen(st: Setting, interpreted: dict, quiet: bool) -> dict:
    """The same closed loop with the controller's and the estimator's NLP functions as compiled
    C: its moves must equal the interpreted ones to CODEGEN_TOL; the per-step speed-up."""
    gen, cc = generated(st)
    if not quiet:
        log.info(f"  generating and compiling the controller's and estimator's C code ({cc})")
    res = run_closed_loop(gen)
    a = np.array([r["level"] for r in interpreted["steps"]])
    b = np.array([r["level"] for r in res["steps"]])
    diff = float(np.max(np.abs(a - b)))
    if not diff <= CODEGEN_TOL:
        raise SolverError(f"--codegen: the compiled controller's moves differ from the "
                          f"interpreted ones by {diff:.3g} (allowed: {CODEGEN_TOL:g})")  # fmt: skip
    si, sg = interpreted["summary"]["solve_s"], res["summary"]["solve_s"]
    return {
        "compiler": cc,
        "flags": st.control.codegen_flags,
        "max_move_difference": diff,
        "per_step_median_s": {"interpreted": si["per_step_median"],
                              "generated": sg["per_step_median"]},
        "speed_up": si["per_step_median"] / sg["per_step_median"],
        # the plant's simulation of one sample in the generated run, and the decision against it
        "plant_sample_median_s": sg["plant_sample_median"],
        "generated_over_plant_sample": sg["per_step_median"] / sg["plant_sample_median"],
    }  # fmt: skip
