"""``jamctl calibrate SCENE --out DIR``: fit the model to a user's data (a ``kind = "calibrate"``
scene) and write ``calibration.json``, ``residuals.csv``, ``fit.png`` and ``fitted.toml`` (a
``kind = "critical"`` scene that runs the fitted model on the data's shapes)."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from jamctl.errors import InputError, SolverError
from jamctl.io import plots
from jamctl.io.data import problem_from_scene
from jamctl.io.output import write_csv, write_json
from jamctl.io.progress import log
from jamctl.solvers import calibration as cal
from jamctl.solvers.sweep import run_sweep


def start_points(prob: cal.Problem, n: int, seed: int) -> list[np.ndarray]:
    """The scene's start, then ``n - 1`` scrambled Halton points inside the bounds."""
    pts = [prob.start.copy()]
    if n > 1:
        from scipy.stats import qmc

        u = qmc.Halton(d=len(prob.free), scramble=True, seed=seed).random(n - 1)
        pts += list(prob.lower + u * (prob.upper - prob.lower))
    return pts


def fit_chunk(job: list) -> list[dict]:
    """Fits from several starts (module level: any sweep executor can run it)."""
    out = []
    for prob, start in job:
        try:
            f = cal.levenberg_marquardt(prob, start)
            out.append({"start": start.tolist(), "theta": f.theta.tolist(), "cost": f.cost,
                        "status": f.status, "iterations": f.iterations})  # fmt: skip
        except SolverError as err:
            out.append({"start": start.tolist(), "theta": None, "cost": None,
                        "status": f"failed: {err}", "iterations": None})  # fmt: skip
    return out


#: Starts of a multi-start fit accepted without ``force``.
MAX_STARTS = 64


def run_calibration(
    scene, out: Path, executor: str = "serial", workers=None, scheduler=None, quiet=False,
    force: bool = False, figure: bool = True,
) -> dict:  # fmt: skip
    """The whole job (files into ``out``; ``figure``: also ``fit.png``); returns the
    ``calibration.json`` object."""
    from jamctl.io import bounds

    prob, opts = problem_from_scene(scene)
    bounds.count(str(scene.path), "calibrate.starts", opts["starts"], MAX_STARTS,
                 "calibrate.starts", force)  # fmt: skip
    t0 = time.perf_counter()
    starts = start_points(prob, opts["starts"], opts["seed"])
    try:
        runs = run_sweep(fit_chunk, [(prob, s) for s in starts], executor, scheduler, workers,
                         chunk=1, label="calibrate", quiet=quiet)  # fmt: skip
    except InputError as err:  # data the fit cannot weigh (see levenberg_marquardt)
        raise InputError(f"{scene.path}: {err}") from None
    ok = [r for r in runs if r["cost"] is not None and r["status"].startswith("converged")]
    if not ok:
        raise SolverError(f"calibrate: no start converged ({runs[0]['status']})")
    best = min(ok, key=lambda r: r["cost"])
    theta = np.array(best["theta"])
    r, J, vals = cal.residuals(prob, theta)
    fit = cal.Fit(theta, 0.5 * float(r @ r), best["status"], best["iterations"], r, J)
    res = cal.statistics(prob, fit)
    for name, st in zip(prob.free, prob.start):
        res["parameters"][name]["start"] = float(st)
    res["starts"] = [{"start": dict(zip(prob.free, s["start"])), "cost": s["cost"],
                      "status": s["status"]} for s in runs]  # fmt: skip
    res["solver"] = {
        "method": "bounded Levenberg-Marquardt, exact Jacobians (CasADi: rootfinder + CVODES)",
        "status": best["status"],
        "iterations": best["iterations"],
        "starts": len(starts),
        "executor": executor,
        "wall_s": round(time.perf_counter() - t0, 3),
    }
    res["data"] = {"series": len(prob.series), "targets": len(prob.targets),
                   "time_series": len(prob.runs), "points": prob.n_points}  # fmt: skip
    res["checks"] = cal.evaluate_checks(prob, theta)
    res["scene"] = scene.name
    res["provenance"] = _provenance(scene, prob, theta)
    _write_residuals(out / "residuals.csv", prob, vals, r)
    write_json(out / "calibration.json", res)
    _write_fitted(out / "fitted.toml", scene, prob, theta)
    if figure:
        plots.save(_plot(prob, vals, r, res), out / "fit.png")
    if not quiet:
        for name, p in res["parameters"].items():
            se = f"+- {p['stderr']:.3g}" if p["stderr"] is not None else no_interval(res, name)
            log.info(f"  {name} = {p['value']:.6g} {se}")
    return res


def no_interval(stats: dict, name: str) -> str:
    """Why a fitted parameter has no interval: it lies in an unidentifiable direction, or the
    fit has no degrees of freedom (as many data as free parameters, or fewer)."""
    weak = {k for c in stats["identifiability"]["unidentifiable"] for k in c["direction"]}
    return "unidentifiable" if name in weak or stats["dof"] > 0 else "no degrees of freedom"


def _write_residuals(path: Path, prob, vals, r) -> None:
    rows = []
    ns, nt = len(prob.series), len(prob.targets)
    for s, m in zip(prob.series, vals):
        for g, y, mm, sg in zip(s.gamma, s.y, m, s.sigma):
            rows.append([s.label, s.what, s.rg, g, y, mm, mm - y, (mm - y) / sg])
    for t, m in zip(prob.targets, vals[ns : ns + nt]):
        rows.append([t.label, t.what, t.rg, t.level, t.y, m[0], m[0] - t.y, (m[0] - t.y) / t.sigma])
    for ts, m in zip(prob.runs, vals[ns + nt :]):
        for x, y, mm, sg in zip(ts.t, ts.y, m, ts.sigma):
            rows.append([ts.label, ts.what, ts.rg, x, y, mm, mm - y, (mm - y) / sg])
    write_csv(path, ["set", "quantity", "rg", "gamma_level_or_t_hat", "data", "model",
                     "residual", "weighted_residual"], rows)  # fmt: skip


def _write_fitted(path: Path, scene, prob, theta) -> None:
    """A runnable ``kind = "critical"`` scene with the fitted values (clearly labelled)."""
    P = dict(scene.parameters)
    P.update({n: float(t) for n, t in zip(prob.free, theta)})
    rgs = sorted({s.rg for s in prob.series} | {t.rg for t in prob.targets})
    levels = sorted({t.level for t in prob.targets if t.level is not None}) or [1.1, 1.13]
    lines = [
        f'description = "FITTED by jamctl calibrate to {scene.name} (not a prediction): '
        'the critical shear of the fitted model"',
        'kind = "critical"',
        "",
        "[parameters]",
    ]
    from jamctl.io.scene import LAYER_KEYS
    from jamctl.io.settings import DIRECT

    hidden = {c for key, (_, consts) in DIRECT.items() if P.get(key) is not None for c in consts}
    for k, val in P.items():
        if val is None or k in LAYER_KEYS:  # no layer in a critical scene (refused there)
            continue
        if k in hidden:  # no effect beside the factor given directly (and refused with it)
            lines.append(f"# {k} = {_toml(val)}: no effect, its factor is given directly")
            continue
        lines.append(f"{k} = {_toml(val)}")
    reading = "coupled" if P["normal_stress_coupling"] else "uncoupled"
    lines += ["", "[critical]", f"rg = {[float(r) for r in rgs]}", f"levels = {levels}",
              "# fitted with one pressure reading: the scene keeps it",
              f'pressure = "{reading}"', ""]  # fmt: skip
    path.write_text("\n".join(lines))


def _toml(val) -> str:
    if isinstance(val, bool):
        return "true" if val else "false"
    if isinstance(val, str):
        return f'"{val}"'
    return repr(val)


_YLABEL = {"tau_cr_ratio": r"critical shear $\tau_{cr}/\tau_{cr}^s$",
           "A_p_ratio": r"shear ordering $A_p/A_p^s$",
           "shear_rate": r"shear rate $d\gamma/d\hat t$", "gamma": r"strain $\gamma$"}  # fmt: skip


_TARGET = {"tau_cr_max_ratio": r"$\tau_{cr}^{max}/\tau_{cr}^s$",
           "tau_cr_min_ratio": r"$\tau_{cr}^{min}/\tau_{cr}^s$",
           "A_xx": r"steady $A_{xx}$", "A_yy": r"steady $A_{yy}$",
           "A_xy": r"steady $A_{xy}$"}  # fmt: skip


def _target_label(t) -> str:
    """A target's tick label in mathtext: the quantity (gamma_cr with its level) and r_g."""
    what = (rf"$\gamma_{{cr}}$ at {t.level:g}" if t.what == "gamma_cr"
            else _TARGET.get(t.what, t.what))  # fmt: skip
    return f"{what}\n($r_g$ = {t.rg:g})"


def _title(prob, stats) -> str:
    """What was fitted to what, and how it ended."""
    names = ", ".join(f"${plots.SYMBOLS.get(n, n.replace('_', chr(92) + '_'))}$"
                      for n in stats["parameters"])  # fmt: skip
    n = sum(len(s.y) for s in prob.series) + len(prob.targets)
    n += sum(len(ts.y) for ts in prob.runs)
    status = "converged" if stats["status"] == "ok" else stats["status"]
    return f"{names} fitted to {n} data points: {status}"


@plots.styled
def _plot(prob, vals, r, stats):
    """Data and fit against strain (or time), the weighted residuals, and the fitted values
    with their 95 % intervals in the figure; a fit to targets only shows data against model."""
    fig, ax = plots.subplots(1, 2, figsize=(11, 4.2))
    ns, nt = len(prob.series), len(prob.targets)
    curves = [(s, s.gamma) for s in prob.series] + [(ts, ts.t) for ts in prob.runs]
    models = vals[:ns] + vals[ns + nt :]
    colours = plots.ordered_colours([c.rg for c, _ in curves]) if curves else []
    k = 0
    for (c, x), m, col in zip(curves, models, colours):
        if k == sum(len(s.y) for s in prob.series):
            k += nt  # the targets' residuals sit between the curves and the time series
        ax[0].plot(x, c.y, "o", ms=3, color=col, label=rf"$r_g$ = {c.rg:g}: data")
        ax[0].plot(x, m, "-", color=col, label=rf"$r_g$ = {c.rg:g}: fit")
        ax[1].plot(x, r[k : k + len(c.y)], ".", color=col)
        k += len(c.y)
    kinds = {c.what for c, _ in curves}
    if curves:
        ax[0].set_xlabel(r"time $\hat t$" if kinds <= {"shear_rate", "gamma"}
                         else r"shear strain $\gamma$ after the reversal")  # fmt: skip
        ax[0].set_ylabel(_YLABEL[kinds.pop()] if len(kinds) == 1 else "data and fit")
        ax[0].legend(fontsize=7, ncols=2)
    elif nt:  # targets only: each target's data (with its tolerance) against the model
        y = np.array([t.y for t in prob.targets])
        s = np.array([t.sigma for t in prob.targets])
        mod = np.array([float(np.ravel(v)[0]) for v in vals[ns : ns + nt]])
        idx = np.arange(nt)
        ax[0].errorbar(idx, y, yerr=s, fmt="o", color="C0", label="data (tolerance)")
        ax[0].plot(idx, mod, "x", color="C3", ms=8, label="fit")
        ax[0].set_xticks(idx, [_target_label(t) for t in prob.targets], fontsize=8)
        ax[0].set_ylabel("target value")
        ax[0].legend(fontsize=7)
        k0 = sum(len(s.y) for s in prob.series)
        ax[1].plot(idx, r[k0 : k0 + nt], "o", color="C0")
        ax[1].set_xticks(idx, [_target_label(t) for t in prob.targets], fontsize=8)
    lines = []
    for name, p in stats["parameters"].items():
        sym = plots.SYMBOLS.get(name, name.replace("_", r"\_"))
        if p["stderr"] is None:
            lines.append(rf"${sym}$ = {p['value']:.4g} ({no_interval(stats, name)})")
        else:
            lo, hi = p["ci95"]
            lines.append(rf"${sym}$ = {p['value']:.4g} $\pm$ {p['stderr']:.2g}, "
                         f"95 %: [{lo:.3g}, {hi:.3g}]")  # fmt: skip
    at = (0.02, 0.02, "bottom") if curves else (0.22, 0.97, "top")  # clear of the data
    ax[0].text(at[0], at[1], "\n".join(lines), transform=ax[0].transAxes, fontsize=7,
               va=at[2], bbox={"fc": "white", "alpha": 0.8, "lw": 0})  # fmt: skip
    fig.suptitle(plots.wrap(_title(prob, stats), 110), fontsize=10)
    ax[1].axhline(0, color="k", lw=0.5)
    ax[1].set(xlabel=r"shear strain $\gamma$ (or time $\hat t$)" if curves else "target",
              ylabel="(model − data)/σ", title="weighted residuals")  # fmt: skip
    return fig


def _provenance(scene, prob, theta) -> dict:
    """The provenance block of a fit: the model at the optimum (free values in), which
    parameters were free, and every fixed setting."""
    from jamctl import provenance

    q = prob.q(theta)
    mu_1, H_over_d = prob.run_parameters(theta)
    P = scene.parameters
    flow = {"rg": P["rg"], "mu_1": float(mu_1), "beta": prob.beta, "H_over_d": float(H_over_d)}
    model = provenance.model(q[3:], float(q[1]), bool(q[2]), flow)
    model["free"] = list(prob.free)
    return provenance.block(
        model,
        {"strain_tol": cal.TOL, "run_reltol": cal.RUN_TOL, "absolute_sigma": prob.absolute_sigma,
         "bounds": {n: [float(a), float(b)] for n, a, b in zip(prob.free, prob.lower,
                                                               prob.upper)}},
    )  # fmt: skip
