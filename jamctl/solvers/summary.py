"""From a recorded trajectory to what users open: case summaries, CSV rows, PNG plots.

Sign convention of reported strain and rate: positive in the direction of the traction applied
right after ``t_hat = 0`` (the first reversal), so gamma grows until jamming and falls after a
second reversal, as in the Letter's Fig. 4. Rates are ``d gamma / d t_hat``.
"""

from __future__ import annotations

import numpy as np

from jamctl.discretise import layer as dae
from jamctl.discretise.setup import Setup
from jamctl.io.schedule import Schedule
from jamctl.model import equations as model
from jamctl.model import strain
from jamctl.solvers import jamming
from jamctl.solvers.jamming import HeldReversal
from jamctl.solvers.simulate import Trajectory

RECOVERY_BAND = 0.01  # recovered: overall rate within 1 % of its steady value at the end


def _median(values) -> float:
    """Median (np.median would import numpy.ma, 17 ms; statistics imports decimal, 3 ms)."""
    v = np.sort(np.asarray(values, float))
    m = len(v) // 2
    return float(v[m]) if len(v) % 2 else float((v[m - 1] + v[m]) / 2)


def _steady_rate(setup: Setup, level: float) -> float:
    """Homogeneous steady rate of the bulk grains at a traction level (d gamma/d t_hat)."""
    s = float(np.sign(level))
    rg = float(setup.rg[0]) if setup.cells == 1 else _median(setup.rg)
    a = strain.steady_state(rg, s, shape=setup.shape)
    return dae.closed_form_cell(
        a,
        abs(level) * setup.tau_scale,
        s,
        rg,
        setup.mu_s,
        setup.mu_1,
        setup.beta,
        setup.H_over_d,
        setup.coupling,
        "planar",
        setup.shape,
    )[2]


def derived(setup: Setup, tr: Trajectory, schedule: Schedule) -> dict:
    """Arrays for output: overall rate, strain, A_p, tau_cr ratio, jammed fraction (+ fields)."""
    arr = tr.arrays()
    n = model.state_size(setup.reduction)
    s_ref = float(np.sign(schedule.first_level()))
    X = arr["x"]
    cells = X[:, :-1].reshape(len(X), setup.cells, n)
    tau = arr["tau_cr"]
    A_p = cells[:, :, 0] + cells[:, :, 1]
    return {
        "t": arr["t"],
        "level": arr["level"],
        "shear_rate": s_ref * arr["sign"] * arr["omega"].mean(axis=1),
        "gamma": s_ref * X[:, -1],
        "A_p": A_p.mean(axis=1),
        "tau_cr_ratio": tau.mean(axis=1) / setup.tau_scale,
        "jammed_fraction": 1.0 - arr["flow"].mean(axis=1),
        "tau_cr_cells": tau,
        "field_rate": s_ref * arr["sign"][:, None] * arr["omega"],
        "field_A_p": A_p,
        "orientation": cells,
    }


def case_summary(
    setup: Setup, tr: Trajectory, schedule: Schedule, d: dict, label: str, wall_s: float
) -> dict:
    """The summary.json entry of one case (null where a value does not apply)."""
    t, rate, gam = d["t"], d["shear_rate"], d["gamma"]
    all_jammed = d["jammed_fraction"] >= 1.0
    after0 = t > 0
    t_jam = gamma_jam = t_unjam = A_jam = None
    idx = np.nonzero(all_jammed & (t >= 0))[0]
    if len(idx):
        k = idx[0]
        t_jam, gamma_jam = float(t[k]), float(gam[k])
        if setup.cells == 1:  # the jammed state, for a later protocol (start = "run")
            A_jam = model.matrices(d["orientation"][k, 0], setup.reduction).tolist()
        later = np.nonzero(~all_jammed[k:])[0]
        if len(later):
            t_unjam = float(t[k + later[0]])
    final_level = schedule.points[-1][1]
    w_final = _steady_rate(setup, final_level)
    t_recover = None
    if w_final > 0:
        tc = max(seg.t0 for seg in schedule.segments())
        outside = np.nonzero(
            (t >= tc) & (np.abs(np.abs(rate) - w_final) > RECOVERY_BAND * w_final)
        )[0]
        if len(outside) == 0:
            t_recover = float(tc)
        elif outside[-1] < len(t) - 1:
            t_recover = float(t[outside[-1] + 1])
    first = schedule.first_level()
    gamma_cr, gamma_cr_note = _gamma_cr(setup, tr.held)
    jammed = t_jam is not None or bool(tr.held and tr.held.jams)
    return {
        "label": label,
        "tau_b_ratio": abs(first),
        "jammed": jammed,
        "jam_note": _jam_note(setup, tr.held, t_jam, jammed),
        "t_jam": t_jam,
        "A_at_jam": A_jam,
        "gamma_jam": gamma_jam,
        "gamma_cr": gamma_cr,
        "gamma_cr_note": gamma_cr_note,
        "held": _held(setup, tr.held),
        "min_margin": _min_margin(setup, tr, d),
        "t_unjam": t_unjam,
        "t_recover": t_recover,
        "steady_shear_rate": float(setup.omega_ref),
        "min_shear_rate": float(np.min(np.abs(rate[after0]))) if np.any(after0) else None,
        "final_shear_rate": float(np.abs(rate[-1])),
        "max_jammed_fraction": float(np.max(d["jammed_fraction"])),
        "events": [{"t_hat": float(e[0]), "kind": e[1], "cells": len(e[2])} for e in tr.events],
        "solver_retries": _retries(tr),
        "wall_s": round(wall_s, 4),
    }


def _retries(tr: Trajectory) -> dict | None:
    """The IDAS calls that failed and were integrated again in shorter steps (the answer
    stands: each shorter step met the tolerances), or None where none failed."""
    if not tr.retries:
        return None
    t, why = tr.retries[0]
    return {"count": len(tr.retries), "first_t_hat": float(t), "why": why}


def _gamma_cr(setup: Setup, held: HeldReversal | None):
    """``gamma_cr`` (strain space, asymptotic) of the first constant-traction stretch, and a
    note saying what it applies to, or why it is null."""
    if held is not None:
        if held.gamma_cr is None:
            return None, f"level {held.level:g} never reaches tau_cr after the reversal"
        return held.gamma_cr, (
            f"constant level {held.level:g} after the reversal (to t_hat {held.until:g})"
        )
    if setup.jam_criterion != "margin":
        return None, "gamma_cr is decided with the margin criterion only"
    if setup.reduction != "planar":
        return None, "gamma_cr is computed for the planar orientation model only"
    if setup.cells > 1:
        return None, "the layer is not uniform: no single strain path (gamma_cr) applies"
    return None, "the traction after t_hat = 0 is a ramp: gamma_cr (a held traction) does not apply"


def _jam_note(setup: Setup, held: HeldReversal | None, t_jam, jammed: bool) -> str:
    """How the case jams (or why not), in words, with the criterion's tolerance."""
    crit = (
        f"stress margin <= {setup.jam_margin:g}"
        if setup.jam_criterion == "margin"
        else f"rate <= {setup.jam_rate_fraction:g} x steady"
    )
    if not jammed:
        if held is not None:
            return f"does not jam: the held level {held.level:g} stays above tau_cr (strain space)"
        return f"no cell reached the criterion ({crit})"
    how = jamming.approach(setup.beta)
    if t_jam is not None:
        late = held is not None and t_jam > held.until
        return f"jammed at t_jam by the criterion ({crit}); approach {how}" + (
            f"; the jam comes after the first hold ended (t_hat {held.until:g}): gamma_cr and "
            "held are that hold's"
            if late
            else ""
        )
    return (
        f"jams in strain space (gamma_cr {held.gamma_cr:.6g}), approach {how}: the criterion "
        f"({crit}) is met only at t_hat {held.t_at_margin:.4g} with the traction held, after "
        f"the hold ends (t_hat {held.until:g})"
    )


def _held(setup: Setup, held: HeldReversal | None) -> dict | None:
    """The strain-space answer of the first hold, with its sensitivities if asked for."""
    if held is None:
        return None
    out = held.as_dict()
    if setup.sensitivities:
        out["sensitivities"] = jamming.held_sensitivities(setup, held)
    return out


def _min_margin(setup: Setup, tr: Trajectory, d: dict) -> float | None:
    """Smallest stress margin of a flowing cell after t_hat = 0 (None if none flows)."""
    arr = tr.arrays()
    keep = arr["t"] >= 0
    keep[0] = False  # the pre-shear's steady state (recorded at t_hat = 0)
    flow = arr["flow"][keep] > 0
    if not flow.any():
        return None
    tau = np.abs(arr["level"][keep]) * setup.tau_scale
    m = jamming.stress_margin(tau[:, None], d["tau_cr_cells"][keep])
    return float(m[flow].min())
