"""``jamctl calibrate SCENE --out DIR``: fit the model to a user's data (a ``kind = "calibrate"``
scene) and write ``calibration.json``, ``residuals.csv``, ``fit.png`` and ``fitted.toml`` (a
``kind = "critical"`` scene that runs the fitted model on the data's shapes)."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from jamctl.errors import SolverError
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
    force: bool = False,
) -> dict:  # fmt: skip
    """The whole job (files into ``out``); returns the ``calibration.json`` object."""
    from jamctl.io import bounds

    prob, opts = problem_from_scene(scene)
    bounds.count(str(scene.path), "calibrate.starts", opts["starts"], MAX_STARTS,
                 "calibrate.starts", force)  # fmt: skip
    t0 = time.perf_counter()
    starts = start_points(prob, opts["starts"], opts["seed"])
    runs = run_sweep(fit_chunk, [(prob, s) for s in starts], executor, scheduler, workers,
                     chunk=1, label="calibrate", quiet=quiet)  # fmt: skip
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
    plots.save(_plot(prob, vals, r), out / "fit.png")
    if not quiet:
        for name, p in res["parameters"].items():
            se = "unidentifiable" if p["stderr"] is None else f"+- {p['stderr']:.3g}"
            log.info(f"  {name} = {p['value']:.6g} {se}")
    return res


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
    for k, val in P.items():
        if val is None:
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


def _plot(prob, vals, r):
    fig, ax = plots.subplots(1, 2, figsize=(11, 4))
    k = 0
    nt = len(prob.targets)
    curves = [(s.label, s.gamma, s.y) for s in prob.series]
    curves += [(ts.label, ts.t, ts.y) for ts in prob.runs]
    models = vals[: len(prob.series)] + vals[len(prob.series) + nt :]
    for (label, x, y), m in zip(curves, models):
        if k == sum(len(s.y) for s in prob.series):
            k += nt  # the targets' residuals sit between the curves and the time series
        line = ax[0].plot(x, y, "o", ms=3, label=label)[0]
        ax[0].plot(x, m, "-", color=line.get_color())
        ax[1].plot(x, r[k : k + len(y)], ".", color=line.get_color())
        k += len(y)
    ax[0].set(xlabel="gamma (curves) or t_hat (time series)", ylabel="data",
              title="data (o) and fit (-)")  # fmt: skip
    ax[1].axhline(0, color="k", lw=0.5)
    ax[1].set(xlabel="gamma or t_hat", ylabel="(model - data)/sigma", title="weighted residuals")
    if curves:
        ax[0].legend(fontsize=7)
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
