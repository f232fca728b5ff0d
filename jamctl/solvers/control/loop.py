"""The closed loop: plant -> measurement -> estimator -> controller -> plant, one sample at a
time; and the open-loop designs applied to the same plant, for comparison."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.special import ndtri

from jamctl.buffers import call
from jamctl.io.control_settings import ControlSettings, EstimatorSettings, PlantSettings
from jamctl.io.scene import Scene
from jamctl.solvers.control import estimator as estimators
from jamctl.solvers.control.codegen import building
from jamctl.solvers.control.controller import NMPC
from jamctl.solvers.control.model import ControlModel
from jamctl.solvers.control.plant import Plant

#: Output rows of the plant simulation per sample (its work and margin are read from them).
ROWS_PER_SAMPLE = 10


@dataclass
class Setting:
    """Everything a closed loop needs that does not depend on the plant: the scene, its
    settings, the controller's model, the controller (built once) and the open-loop plan."""

    scene: Scene
    control: ControlSettings
    estimator: EstimatorSettings
    plant: PlantSettings
    cm: ControlModel
    plan: dict  # the open-loop nominal design (times, levels, its strain at the nodes)
    robust_plan: dict | None = None
    nmpc: NMPC | None = None  # the controller's NLP, built on first use
    mhe: estimators.MHEProblem | None = None  # the MHE's NLP, built on first use
    filters: estimators.FilterSteps | None = None  # the filter's steps, built on first use
    codegen: dict = field(default_factory=dict)  # solver options of generated code

    @property
    def pre_level(self) -> float:
        return self.control.level_max

    def plan_strain(self, t: float) -> float:
        """The open-loop plan's strain at ``t`` (linear between its nodes)."""
        return float(np.interp(t, self.plan["times"], self.plan["gamma"]))


def run_closed_loop(st: Setting, plant: PlantSettings | None = None, quiet: bool = True) -> dict:
    """One closed-loop run on ``plant`` (default: the scene's): ``{"steps", "summary"}``
    (``quiet=False``: a progress line on a terminal, and to ``jamctl.on_progress``)."""
    from jamctl.io.progress import ProgressLine

    plant = plant or st.plant
    spec, cm = st.control, st.cm
    with building(st.codegen):
        if st.nmpc is None:
            st.nmpc = NMPC(cm, spec, st.codegen)
        if st.mhe is None and st.estimator.kind == "mhe":
            st.mhe = estimators.MHEProblem(cm, st.estimator, spec.sample, st.codegen)
        if st.filters is None:
            st.filters = estimators.FilterSteps(cm, st.estimator, st.estimator.window,
                                                spec.horizon, st.codegen)  # fmt: skip
    nmpc = st.nmpc
    nmpc.reset()
    pl = _plant(st, plant)
    est = estimators.make(cm, st.estimator, plant.noise, spec.sample, st.filters, st.mhe)
    z = float(ndtri(spec.confidence))
    K, dt, T, N = spec.samples, spec.sample, spec.final_time, spec.horizon
    tau_s = cm.base.tau_s
    rows, level_now, prev = [], None, None
    bar = ProgressLine(K, "closed loop", quiet, unit=" samples")
    for k in range(K + 1):
        t = k * dt
        truth = pl.truth()
        t_decide = time.perf_counter()  # from the measurement to the move: all the user waits for
        if est.kind == "none":
            y = pl.measure(cm.measure, truth) if k else np.full(len(cm.measure), np.nan)
            e = est.observe_truth(truth)
        elif k == 0:  # the reversal: the model's prior, nothing measured yet
            e = {"xi": cm.start(), "P": est.P, "solve_s": 0.0, "iterations": 0,
                 "status": "prior"}  # fmt: skip
            y = np.full(len(cm.measure), np.nan)
        else:
            y = pl.measure(cm.measure, truth)
            e = est.observe(*prev, y)
        xi = e["xi"]
        row = {"t_hat": t, "k": k}
        if k < K:
            h = [dt if t + (j + 1) * dt <= T * (1 + 1e-12) else 0.0 for j in range(N)]
            t_end = t + sum(h)
            target = spec.goal_strain if t_end >= T * (1 - 1e-12) else st.plan_strain(t_end)
            start = nmpc.guess(xi, level_now, h)  # the plan the back-off is propagated along
            back = backoffs(st, est, e, start[0], h, z)
            m = nmpc.move(xi, level_now, h, target - xi[3], back, start)
            L0, L1 = float(m["levels"][0]), float(m["levels"][1])
        else:  # the final instant: nothing more to decide
            m = {"status": "end", "fallback": False, "solve_s": 0.0, "iterations": 0}
            L0 = L1 = level_now
            back = np.zeros(1)
        decide_s = time.perf_counter() - t_decide
        row.update(_row(st, pl, truth, y, xi, L0, float(back[min(1, len(back) - 1)]), e, m, k))
        row["timing"] = {"decision_s": decide_s}  # measured, so not part of a reproducible row
        rows.append(row)
        if k < K:
            t0 = time.perf_counter()
            pl.apply(t + dt, L0, L1)
            row["plant"] = {"simulate_s": time.perf_counter() - t0}  # this sample's simulation
            prev, level_now = (L0 * tau_s, L1 * tau_s), L1
            bar.update()
    bar.close()
    return {"steps": rows, "summary": _summary(st, pl, rows, est)}


def backoffs(st: Setting, est, e: dict, levels, h: list[float], z: float) -> np.ndarray:
    """The back-off of the margin at every node of the horizon: ``z`` sd of log tau_cr under the
    estimate's covariance propagated along the planned levels (the previous plan shifted, the
    linearised model and its model error per sample), so that what the estimate does not know
    (an estimated parameter above all) is covered where it matters, e.g. at the threshold's peak
    after the reversal, before it is reached."""
    P = np.atleast_2d(np.asarray(e["P"], float))
    if est.kind == "none" or not P.any():
        return np.zeros(len(h) + 1)
    tau = np.asarray(levels, float) * st.cm.base.tau_s
    U = np.vstack([h, tau[:-1], tau[1:]])
    return z * call(st.filters.spread, e["xi"], P, U)[0].ravel()


def _plant(st: Setting, plant: PlantSettings) -> Plant:
    return Plant(st.scene, plant, st.cm.base.tau_s, st.cm.base.s, st.pre_level,
                 st.control.sample / ROWS_PER_SAMPLE)  # fmt: skip


def _row(st, pl, truth, y, xi, level, back, e, m, k) -> dict:
    """One ``control.json`` step: applied traction, measured / estimated / true quantities,
    margins, solve statistics."""
    cm = st.cm
    tau = level * cm.base.tau_s
    yhat = np.array(cm.output(xi, tau)[0]).ravel()
    meas = dict(zip(cm.measure, y))
    est_rate = float(yhat[list(cm.measure).index("rate")]) if "rate" in cm.measure else None
    tcr_true = float(np.max(np.asarray(pl.sim.critical_shear(pl.stepper.x, pl.s))))
    out = {
        "tau_b": tau,
        "level": level,
        "A_p_true": truth["A_p"],
        "A_p_estimated": float(xi[0] + xi[1]),
        "rate_measured": _num(meas.get("rate")),
        "rate_estimated": est_rate,
        "rate_true": truth["rate"] if k else None,
        "gamma_measured": _num(meas.get("strain")),
        "gamma_estimated": float(xi[3]),
        "gamma_true": truth["gamma"],
        "margin_estimated": cm.margin(xi, level),
        "margin_true": tau / tcr_true - 1.0,
        "back_off": back,
        "controller": {"status": m["status"], "fallback": m["fallback"],
                       "solve_s": m["solve_s"], "iterations": m["iterations"]},
        "estimator": {"status": e["status"], "solve_s": e["solve_s"],
                      "iterations": e["iterations"]},
    }  # fmt: skip
    for i, name in enumerate(cm.estimate):
        out[f"{name}_estimated"] = float(xi[4 + i])
    if "ekf_xi" in e:  # None where the baseline's update failed
        out["A_p_ekf"] = None if e["ekf_xi"] is None else float(e["ekf_xi"][0] + e["ekf_xi"][1])
    return out


def _num(x):
    return None if x is None or not np.isfinite(x) else float(x)


def plant_record(pl: Plant) -> dict:
    """What the plant did, read from its simulation (every recorded row from the reversal on).

    ``jammed``: the layer stopped (every cell jammed), as in simulation summaries; a layered
    plant can also jam in part (a band), reported as ``max_jammed_fraction`` and
    ``t_first_cell_jam``. ``min_true_margin``: the smallest ``|tau_b|/tau_cr - 1`` of any cell
    (at most the jamming tolerance where a cell jammed). Also the final strain and the work
    ``int |tau_b| d gamma`` (sigma_n x strain)."""
    tr = pl.stepper.trajectory
    # every row after the pre-shear: from the reversal at t = 0+ (the first row in direction s)
    keep = np.cumsum(np.asarray(tr.sign) == pl.s) > 0
    t = np.asarray(tr.t)[keep]
    lv = np.abs(np.asarray(tr.level))[keep] * pl.setup.tau_scale
    tcr = np.asarray(tr.tau_cr)[keep]
    gam = pl.s * np.asarray(tr.x)[keep, -1]
    jam_frac = 1.0 - np.asarray(tr.flow)[keep].mean(axis=1)
    stopped = np.nonzero(jam_frac >= 1.0)[0]
    some = np.nonzero(jam_frac > 0.0)[0]
    work = float(np.sum(0.5 * (lv[1:] + lv[:-1]) * np.diff(gam)))
    return {
        "jammed": bool(stopped.size),
        "t_jam": float(t[stopped[0]]) if stopped.size else None,
        "max_jammed_fraction": float(jam_frac.max()),
        "t_first_cell_jam": float(t[some[0]]) if some.size else None,
        "gamma_final": float(gam[-1]),
        "work": work,
        "min_true_margin": float(np.min(lv[:, None] / tcr - 1.0)),
    }


def _summary(st: Setting, pl: Plant, rows: list, est) -> dict:
    spec = st.control
    rec = plant_record(pl)
    after = [r for r in rows if r["k"] >= max(st.estimator.window, 1) and r["k"] > 0]
    err = [abs(r["A_p_estimated"] - r["A_p_true"]) for r in after]
    ekf = [abs(r["A_p_ekf"] - r["A_p_true"]) for r in after if r.get("A_p_ekf") is not None]
    ctl = [r["controller"]["solve_s"] for r in rows[:-1]]
    est_s = [r["estimator"]["solve_s"] for r in rows[1:]]
    # the whole step (estimator with its filter steps, back-off, controller), samples 1 on
    per = [r["timing"]["decision_s"] for r in rows[1:-1]]
    return {
        **rec,
        "goal_reached": bool(rec["gamma_final"] >= spec.goal_strain * (1 - spec.goal_tolerance)),
        "fallbacks": sum(r["controller"]["fallback"] for r in rows),
        # samples whose SQP solve failed and IPOPT, from the same start, solved
        "rescues": sum(
            r["controller"]["status"].startswith("sqp: ")
            and "; ipopt: " in r["controller"]["status"]
            and not r["controller"]["fallback"]
            for r in rows
        ),  # fmt: skip
        # MHE windows whose fit did not converge (the estimate then moved on by one filter step)
        "estimator_failures": sum(
            r["estimator"]["status"] not in (*estimators.SOLVED, "ok", "prior", "true state")
            for r in rows
        ),  # fmt: skip
        "estimator": est.kind,
        "estimation_error": {
            "A_p_max_after_window": max(err) if err else None,
            "A_p_rms_after_window": float(np.sqrt(np.mean(np.square(err)))) if err else None,
            "ekf_A_p_max_after_window": max(ekf) if ekf else None,
            # samples at which the EKF beside the MHE failed (its A_p is null there)
            "ekf_failures": sum(r.get("A_p_ekf", 0.0) is None for r in rows),
        },
        "solve_s": {
            "controller_median": float(np.median(ctl)),
            "controller_max": float(np.max(ctl)),
            "estimator_median": float(np.median(est_s)) if est_s else 0.0,
            "estimator_max": float(np.max(est_s)) if est_s else 0.0,
            "per_step_median": float(np.median(per)) if per else float(np.median(ctl)),
            "plant_sample_median": float(np.median([r["plant"]["simulate_s"] for r in rows[:-1]])),
        },
    }


def run_open_loop(st: Setting, plan: dict, plant: PlantSettings | None = None) -> dict:
    """An open-loop schedule (a protocol design) applied to the plant: what it did."""
    pl = _plant(st, plant or st.plant)
    t0 = time.perf_counter()
    times, levels = plan["times"], plan["levels"]
    for k in range(len(times) - 1):
        pl.apply(times[k + 1], levels[k], levels[k + 1])
    rec = plant_record(pl)
    spec = st.control
    rec["goal_reached"] = bool(rec["gamma_final"] >= spec.goal_strain * (1 - spec.goal_tolerance))
    rec["simulate_s"] = time.perf_counter() - t0
    return rec
