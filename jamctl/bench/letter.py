"""The Letter, read by calibration (``jamctl bench letter``; docs: *The Letter, read by
calibration*).

Each *reading* is a pressure reading (coupling on / off), a rate-magnitude convention, and a set
of free Eq. (5) constants fitted (weighted least squares, :mod:`jamctl.solvers.calibration`) to
the Letter's four strain-space numbers at r_g = 0.6: tau_cr^max 1.19, tau_cr^min 0.98, gamma_cr
0.62 and 0.83 at 1.1 and 1.13 (tolerance: half a unit of the last printed digit, 0.005). The
fitted model is then *evaluated* (not fitted) on the Letter's other statements: the most
hardening of the plotted shapes at r_g = 0.6, the least hardening 6 %, the Fig. 5 case 1.2
flowing (tau_cr^max < 1.2), and the Fig. 4 statements that need a time integration (t_jam ~ 400
at 1.1 with the default mu_1 and margin; 1.13 recovering slower than 1.1). A reading "strain x k"
keeps the printed model and fits one factor between the Letter's strain and jamctl's.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from jamctl.errors import SolverError
from jamctl.letter import LETTER
from jamctl.model import equations as model
from jamctl.solvers import calibration as cal

TOL = 0.005  # half a unit of the Letter's last printed digit
PLOTTED = (0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)
FREE_SETS = ((), ("psi_c",), ("lambda_k",), ("eta_c",), ("psi_c", "eta_c"),
             ("lambda_k", "psi_c", "eta_c"))  # fmt: skip
#: The fits' bounds. eta_c's upper one is the largest admissible at every plotted shape
#: (eta = eta_c atan(eta_k |r_g|) < 1 at r_g = 0.9: eta_c < 0.75988), less 1e-4 of it, so
#: that a reading fitted at r_g = 0.6 can be evaluated at all of them.
ETA_C_MAX = (1 - 1e-4) / float(np.arctan(model.SHAPE_CONSTANTS["eta_k"] * max(PLOTTED)))
BOUNDS = {"psi_c": (0.05, 5.0), "lambda_k": (0.5, 30.0), "eta_c": (0.05, ETA_C_MAX)}


def targets() -> list[cal.Target]:
    L = LETTER
    return [
        cal.Target("tau_cr_max_ratio", 0.6, "tau_cr_max_ratio", L["tau_cr_max_ratio"], TOL),
        cal.Target("tau_cr_min_ratio", 0.6, "tau_cr_min_ratio", L["tau_cr_min_ratio"], TOL),
        cal.Target("gamma_cr.1.1", 0.6, "gamma_cr", L["gamma_cr_1.1"], TOL, 1.1),
        cal.Target("gamma_cr.1.13", 0.6, "gamma_cr", L["gamma_cr_1.13"], TOL, 1.13),
    ]


def fit_reading(coupling: bool, rate_magnitude: str, free: tuple) -> dict:
    """Fit one reading; the fitted values, each target's model value and the weighted RMS."""
    q0 = np.r_[0.6, 0.38, 1.0 if coupling else 0.0, model.shape_vector(None, None, rate_magnitude)]
    start = np.array([model.SHAPE_CONSTANTS[n] for n in free])
    lo = np.array([BOUNDS[n][0] for n in free])
    hi = np.array([BOUNDS[n][1] for n in free])
    prob = cal.Problem(free, lo, hi, np.clip(start, lo, hi), q0, [], targets())
    t0 = time.perf_counter()
    try:
        if free:
            f = cal.levenberg_marquardt(prob, prob.start)
            theta, status, r = f.theta, f.status, f.r
        else:
            theta, status = start, "nothing free (the printed model)"
            r = cal.residuals(prob, theta)[0]
    except SolverError as err:
        return {"status": f"failed: {err}", "free": list(free)}
    vals = cal.residuals(prob, theta)[2]
    return {
        "free": list(free),
        "fitted": dict(zip(free, map(float, theta))),
        "status": status,
        "wall_s": round(time.perf_counter() - t0, 2),
        "targets": {t.label: float(v[0]) for t, v in zip(prob.targets, vals)},
        "weighted_rms": float(np.sqrt(np.mean(r**2))),
        "q": prob.q(theta).tolist(),
    }


def evaluate(q, coupling: bool, strain_factor: float = 1.0) -> dict:
    """The Letter's statements under parameters ``q`` (strain-model vector)."""
    import jamctl

    keys = _keys(q)
    crit = jamctl.critical_shear(list(PLOTTED), (1.1, 1.13), normal_stress_coupling=coupling,
                                 **keys)  # fmt: skip
    hard = {c.rg: c.tau_cr_max_ratio for c in crit}
    c6 = crit[PLOTTED.index(0.6)]
    return {
        "tau_cr_max_ratio": c6.tau_cr_max_ratio,
        "tau_cr_min_ratio": c6.tau_cr_min_ratio,
        "gamma_cr.1.1": None if c6.gamma_cr[1.1] is None else c6.gamma_cr[1.1] * strain_factor,
        "gamma_cr.1.13": None if c6.gamma_cr[1.13] is None else c6.gamma_cr[1.13] * strain_factor,
        "argmax_rg": max(hard, key=hard.get),
        "least_hardening": min(hard.values()) - 1.0,
        "fig5_1.2_flows": bool(c6.tau_cr_max_ratio < 1.2),
    }


def evaluate_time(q, coupling: bool) -> dict:
    """Fig. 4 statements by the time DAE (default mu_1, jam_margin)."""
    import jamctl

    sc = jamctl.load_scene("fig4_double_reversal", normal_stress_coupling=coupling, **_keys(q))
    res = jamctl.simulate(sc)
    a, b = res["1.1"], res["1.13"]
    rec = [None if c.t_recover is None else c.t_recover - 900.0 for c in (a, b)]
    return {
        "t_jam.1.1": a.t_jam,
        "t_jam_held.1.1": a.summary["held"]["t_at_margin"] if a.summary["held"] else None,
        "recovery_after_reversal": rec,
        "1.13_recovers_slower": None if None in rec else bool(rec[1] > rec[0]),
    }


def _keys(q) -> dict:
    """Scene keys of a strain-model q (the Eq. 5 part that differs from the defaults)."""
    names = model.SHAPE_VECTOR
    out = {}
    for n, v, d in zip(names, q[3:], model.DEFAULT_SHAPE):
        if n in model.SHAPE_CONSTANTS and v != d:
            out[n] = float(v)
    if q[-1] != 1.0:
        out["rate_magnitude"] = "frobenius"
    return out


def reproduced(ev: dict, tm: dict | None) -> dict:
    L = LETTER
    ok = {
        "tau_cr_max 1.19": abs(ev["tau_cr_max_ratio"] - L["tau_cr_max_ratio"]) <= TOL,
        "tau_cr_min 0.98": abs(ev["tau_cr_min_ratio"] - L["tau_cr_min_ratio"]) <= TOL,
        "gamma_cr 0.62": ev["gamma_cr.1.1"] is not None
        and abs(ev["gamma_cr.1.1"] - L["gamma_cr_1.1"]) <= TOL,
        "gamma_cr 0.83": ev["gamma_cr.1.13"] is not None
        and abs(ev["gamma_cr.1.13"] - L["gamma_cr_1.13"]) <= TOL,
        "most hardening at 0.6": ev["argmax_rg"] == L["rg_most_hardening"],
        "least hardening 6 %": abs(ev["least_hardening"] - L["least_hardening"]) <= 0.005,
        "Fig. 5: 1.2 flows": ev["fig5_1.2_flows"],
    }
    if tm is not None:
        ok["t_jam ~ 400 (not fitted: mu_1)"] = (
            tm["t_jam.1.1"] is not None and abs(tm["t_jam.1.1"] / L["t_jam_1.1"] - 1) <= 0.05
        )
        ok["1.13 recovers slower"] = bool(tm["1.13_recovers_slower"])
    return ok


def run(out: Path, quiet: bool = False) -> dict:
    from jamctl.io.output import write_csv, write_json
    from jamctl.io.progress import log

    say = (lambda m: None) if quiet else (lambda m: log.info("  " + m))
    rows, readings = [], []
    for coupling in (True, False):
        for rm in ("letter", "frobenius"):
            for free in FREE_SETS:
                fr = fit_reading(coupling, rm, free)
                label = (f"coupling {'on' if coupling else 'off'}, {rm}, free "
                         f"{'+'.join(free) or 'none'}")  # fmt: skip
                if "q" not in fr:
                    readings.append({"reading": label, **fr})
                    say(f"{label}: {fr['status']}")
                    continue
                ev = evaluate(fr["q"], coupling)
                ok = reproduced(ev, None)
                readings.append({"reading": label, **fr, "evaluated": ev, "reproduced": ok})
                say(f"{label}: rms {fr['weighted_rms']:.3g}, {sum(ok.values())}/{len(ok)}")
    # the strain-factor reading: printed model, gamma_Letter = k gamma_jamctl (k by least squares)
    for coupling in (True, False):
        base = evaluate(np.r_[0.6, 0.38, float(coupling), model.DEFAULT_SHAPE], coupling)
        g = np.array([base["gamma_cr.1.1"], base["gamma_cr.1.13"]])
        y = np.array([LETTER["gamma_cr_1.1"], LETTER["gamma_cr_1.13"]])
        k = float(g @ y / (g @ g))
        ev = evaluate(np.r_[0.6, 0.38, float(coupling), model.DEFAULT_SHAPE], coupling, k)
        readings.append({"reading": f"coupling {'on' if coupling else 'off'}, strain x k",
                         "fitted": {"k": k}, "evaluated": ev,
                         "reproduced": reproduced(ev, None)})  # fmt: skip
    ranked = [r for r in readings if "reproduced" in r]
    for r in ranked:
        r["score"] = sum(r["reproduced"].values())
    # most statements reproduced, then the smallest residual; the Letter's own rate convention
    # among equivalent readings (frobenius with psi_c is letter with psi_c / sqrt(2))
    fitted = [r for r in ranked if r.get("fitted") and "weighted_rms" in r]
    best = max(fitted, key=lambda r: (r["score"], -round(r["weighted_rms"], 6),
                                      ", letter," in r["reading"]))  # fmt: skip
    if "q" in best:
        tm = evaluate_time(best["q"], best["reading"].startswith("coupling on"))
        best["evaluated_time"] = tm
        best["reproduced"] = reproduced(best["evaluated"], tm)
        best["score"] = sum(best["reproduced"].values())
    for r in ranked:
        rows.append([r["reading"], r.get("weighted_rms"), r["score"], len(r["reproduced"]),
                     "; ".join(f"{k}={v:.5g}" for k, v in r.get("fitted", {}).items()),
                     *(int(v) for v in r["reproduced"].values())][:12])  # fmt: skip
    write_csv(out / "letter_readings.csv", ["reading", "weighted_rms", "reproduced", "of",
              "fitted", *ranked[0]["reproduced"].keys()], rows)  # fmt: skip
    res = {"tolerance": TOL, "letter": LETTER, "readings": readings, "best": best["reading"]}
    from jamctl.provenance import machine

    res["measured_on"] = machine()
    write_json(out / "letter_study.json", res)
    return res
