"""Protocol verification: every designed schedule simulated by the IDAS simulator and
checked between the control points (margin, goal, no jam)."""

from __future__ import annotations

import numpy as np

from jamctl.discretise.setup import Setup
from jamctl.io.schedule import Schedule
from jamctl.solvers.protocol.problem import Problem
from jamctl.solvers.simulate import Simulator


# --------------------------------------------------------------------------------------------
# verification by the foundation's simulator
# --------------------------------------------------------------------------------------------
def verify(prob: Problem, times, levels, points_per_interval: int = 20) -> dict:
    """Forward-simulate the schedule (IDAS, reltol 1e-10) and check margin and goal between the
    control points."""
    s = prob.s
    setup = Setup(
        cells=1,
        reduction="planar",
        a0=prob.a0[None, :],
        rg=np.array([prob.rg]),
        mu_s=prob.mu_s,
        mu_1=prob.mu_1,
        beta=prob.beta,
        H_over_d=prob.H_over_d,
        alpha=0.0,
        coupling=prob.coupling,
        tau_scale=prob.tau_s,
        omega_ref=prob.omega_ref,
        jam_criterion=prob.jam_criterion,
        jam_margin=max(prob.jam_margin, 1e-9),  # reltol 1e-10 below: at least 10 reltol
        jam_rate_fraction=prob.jam_rate_fraction,
        reltol=1e-10,
        abstol=1e-12,
        output_dt=(times[-1] - times[0]) / (len(times) - 1) / points_per_interval,
        shape=prob.shape,
    )
    pre = prob.start_level * (-s) if prob.start_jammed else -s * max(levels[0], 1.0 + 1e-3)
    pts = tuple((float(t), float(s * lv)) for t, lv in zip(times, levels))
    tr = Simulator(setup).run(Schedule(pre=pre, points=pts))
    X = np.asarray(tr.x)
    t = np.asarray(tr.t)
    keep = t > 0
    tcr = np.asarray(tr.tau_cr)[keep, 0] / prob.tau_s  # Eq. (7), recorded by the simulation
    lv = np.abs(np.asarray(tr.level)[keep])
    margin = lv / tcr - 1.0
    gamma = s * X[keep, -1] - (s * X[0, -1])
    # a jam after the start, or one at t = 0 that no unjam follows: a layer the schedule never
    # set flowing (a jammed start is unjammed by the protocol; one left at rest is jammed)
    jammed = any(e[1] == "jam" and e[0] > 0 for e in tr.events) or (
        any(e[1] == "jam" and e[0] == 0 for e in tr.events)
        and not any(e[1] == "unjam" for e in tr.events)
    )
    # verified: no jamming, the goal strain reached (to verify_slack relative: the transcription's
    # discretisation error) and the margin held between the control points (to verify_slack)
    ok = (
        not jammed
        and float(gamma[-1]) >= prob.gamma_goal * (1 - prob.verify_slack)
        and float(margin.min()) >= prob.margin - prob.verify_slack
    )
    return {
        "verified": bool(ok),
        "min_margin": float(margin.min()),
        "jammed": bool(jammed),
        "gamma_final": float(gamma[-1]),
        "t": t[keep],
        "level": lv,
        "margin": margin,
        "rate": np.asarray(tr.omega)[keep, 0],
        "gamma": gamma,
    }
