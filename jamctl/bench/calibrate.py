"""Calibration speed (``jamctl bench calibrate``): a Fig. 2-sized fit (8 shapes x 200 points of
tau_cr/tau_cr^s, 3 free Eq. 5 constants) by jamctl (exact Jacobians, Levenberg-Marquardt)
against ``scipy.optimize.least_squares`` on the SciPy baseline with finite differences (what a
user would write), from the same start, in the same run; medians of ``repeats``.

Data: the SciPy baseline (:func:`jamctl.bench.baselines.reversal_curves`, DOP853 rtol 1e-12) at
known constants plus seeded Gaussian noise (sigma 1e-3), p = sigma_n.
"""

from __future__ import annotations

import statistics
import time
from pathlib import Path

import numpy as np

from jamctl.bench import baselines
from jamctl.solvers import calibration as cal

TRUTH = {"psi_c": 1.05, "lambda_k": 4.2, "eta_c": 0.7}
START = {"psi_c": 0.85, "lambda_k": 5.5, "eta_c": 0.746}
BOUNDS = {"psi_c": (0.1, 2.0), "lambda_k": (1.0, 20.0), "eta_c": (0.1, 0.9)}
RGS = (0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)
SIGMA = 1e-3
_NAMES = {"psi_c": "ψ_c", "lambda_k": "λ_k", "eta_c": "η_c", "mu_1": "μ_1"}


def _free(names) -> str:
    """The free constants as a reader writes them: 'ψ_c, λ_k and η_c'."""
    w = [_NAMES.get(n, n) for n in names]
    return ", ".join(w[:-1]) + " and " + w[-1] if len(w) > 1 else w[0]


def synthetic(points: int = 200, seed: int = 0, rgs=RGS, truth=TRUTH
              ) -> list[tuple[float, np.ndarray, np.ndarray]]:  # fmt: skip
    """``[(rg, gamma, tau_cr ratio + noise)]``: the SciPy baseline at ``truth``, p = sigma_n."""
    rng = np.random.default_rng(seed)
    g = np.linspace(0.0, 20.0, points)
    out = []
    for rg in rgs:
        t, _ = baselines.reversal_curves(rg, g, truth, coupling=False)
        out.append((rg, g, t + SIGMA * rng.normal(size=points)))
    return out


def jamctl_problem(data) -> cal.Problem:
    from jamctl.model import equations as model

    names = tuple(TRUTH)
    q0 = np.r_[0.0, 0.38, 0.0, model.DEFAULT_SHAPE]
    series = [cal.Series(f"rg={rg}", rg, "tau_cr_ratio", g, y, np.full(len(g), SIGMA))
              for rg, g, y in data]  # fmt: skip
    return cal.Problem(names, np.array([BOUNDS[n][0] for n in names]),
                       np.array([BOUNDS[n][1] for n in names]),
                       np.array([START[n] for n in names]), q0, series)  # fmt: skip


def scipy_fit(data, rtol: float):
    """least_squares (trust region reflective, 2-point finite differences) on the baseline."""
    from scipy.optimize import least_squares

    names = tuple(TRUTH)

    def fun(x):
        c = dict(zip(names, x))
        return np.concatenate(
            [
                (baselines.reversal_curves(rg, g, c, coupling=False, rtol=rtol)[0] - y) / SIGMA
                for rg, g, y in data
            ]  # fmt: skip
        )

    r = least_squares(fun, [START[n] for n in names],
                      bounds=([BOUNDS[n][0] for n in names], [BOUNDS[n][1] for n in names]),
                      xtol=1e-12, ftol=1e-12, gtol=1e-12)  # fmt: skip
    return r.x, 0.5 * float(r.fun @ r.fun), int(r.nfev)


def run(out: Path, repeats: int = 3, quiet: bool = False) -> dict:
    from jamctl.io.output import write_json
    from jamctl.io.progress import log

    say = (lambda m: None) if quiet else (lambda m: log.info("  " + m))
    data = synthetic()
    prob = jamctl_problem(data)
    cal.levenberg_marquardt(prob, prob.start)  # warm-up: CasADi functions built once per process
    jt, st = [], {1e-8: [], 1e-10: []}
    for _ in range(repeats):
        t0 = time.perf_counter()
        f = cal.levenberg_marquardt(prob, prob.start)
        jt.append(time.perf_counter() - t0)
        for rtol in st:
            t0 = time.perf_counter()
            x, c, nfev = scipy_fit(data, rtol)
            st[rtol].append((time.perf_counter() - t0, x, c, nfev))
    res = {
        "problem": f"{len(RGS)} shapes × {len(data[0][1])} points, {_free(TRUTH)} free, "
        f"noise sd {SIGMA}, p = σ_n, data from the SciPy baseline",
        "repeats": repeats,
        "jamctl": {
            "median_s": statistics.median(jt),
            "cost": f.cost,
            "iterations": f.iterations,
            "theta": dict(zip(TRUTH, f.theta.tolist())),
            "status": f.status,
        },
        "truth": TRUTH,
    }
    for rtol, runs in st.items():
        tm = statistics.median(r[0] for r in runs)
        res[f"scipy_least_squares_rtol_{rtol:g}"] = {
            "median_s": tm,
            "cost": runs[-1][2],
            "nfev": runs[-1][3],
            "theta": dict(zip(TRUTH, runs[-1][1].tolist())),
            "ratio_scipy_over_jamctl": tm / statistics.median(jt),
            "cost_rel_diff_vs_jamctl": (runs[-1][2] - f.cost) / f.cost,
        }
        say(f"calibrate: jamctl {statistics.median(jt):.2f} s (cost {f.cost:.6g}), SciPy "
            f"rtol {rtol:g} {tm:.2f} s (cost {runs[-1][2]:.6g})")  # fmt: skip
    res["time_series"] = time_series_case(repeats, say)
    res["whole_process"] = whole_process(repeats, say)
    from jamctl.provenance import machine

    res["measured_on"] = machine()
    write_json(out / "bench_calibrate.json", res)
    return res


#: The time-series fit: a held reversal (r_g 0.6, level 1.1, coupling on), 200 shear-rate
#: points to t_hat = 300, free psi_c, lambda_k, mu_1.
TS_TRUTH = {"psi_c": 1.05, "lambda_k": 4.2, "mu_1": 30.0}
TS_START = {"psi_c": 0.85, "lambda_k": 5.5, "mu_1": 45.2}
TS_BOUNDS = {"psi_c": (0.1, 2.0), "lambda_k": (1.0, 20.0), "mu_1": (5.0, 200.0)}
TS_SIGMA = 1e-5


def time_series_case(repeats: int, say) -> dict:
    from scipy.optimize import least_squares

    from jamctl.model import equations as model

    rng = np.random.default_rng(0)
    t = np.linspace(1.5, 300.0, 200)
    c = {k: v for k, v in TS_TRUTH.items() if k != "mu_1"}
    om, _ = baselines.held_run(0.6, 1.1, t, c, mu_1=TS_TRUTH["mu_1"], rtol=1e-12)
    y = om + TS_SIGMA * rng.normal(size=len(t))
    names = tuple(TS_TRUTH)
    lo = np.array([TS_BOUNDS[n][0] for n in names])
    hi = np.array([TS_BOUNDS[n][1] for n in names])
    x0 = np.array([TS_START[n] for n in names])
    run = cal.TimeSeries("run", 0.6, 1.1, "shear_rate", t, y, np.full(len(t), TS_SIGMA))
    q0 = np.r_[0.6, 0.38, 1.0, model.DEFAULT_SHAPE]
    prob = cal.Problem(names, lo, hi, x0, q0, runs=[run])
    cal.levenberg_marquardt(prob, x0)  # warm-up (CasADi functions built once per process)
    jt, st = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        f = cal.levenberg_marquardt(prob, x0)
        jt.append(time.perf_counter() - t0)

        def fun(x):
            cc = {"psi_c": x[0], "lambda_k": x[1]}
            return (baselines.held_run(0.6, 1.1, t, cc, mu_1=x[2], rtol=1e-10)[0] - y) / TS_SIGMA

        t0 = time.perf_counter()
        r = least_squares(fun, x0, bounds=(lo, hi), xtol=1e-12, ftol=1e-12, gtol=1e-12)
        st.append((time.perf_counter() - t0, r))
    sc = st[-1][1]
    out = {
        "problem": f"held reversal, {len(t)} shear-rate points to t̂ = 300, {_free(names)} free, "
        f"noise sd {TS_SIGMA}, data from the SciPy baseline (LSODA 1e-12)",
        "jamctl": {"median_s": statistics.median(jt), "cost": f.cost, "iterations": f.iterations,
                   "theta": dict(zip(names, f.theta.tolist())), "status": f.status},
        "scipy_least_squares_lsoda_rtol_1e-10": {
            "median_s": statistics.median(x[0] for x in st),
            "cost": 0.5 * float(sc.fun @ sc.fun), "nfev": int(sc.nfev),
            "theta": dict(zip(names, sc.x.tolist())),
        },
    }  # fmt: skip
    s = out["scipy_least_squares_lsoda_rtol_1e-10"]
    s["ratio_scipy_over_jamctl"] = s["median_s"] / out["jamctl"]["median_s"]
    s["cost_rel_diff_vs_jamctl"] = (s["cost"] - f.cost) / f.cost
    say(f"time series: jamctl {out['jamctl']['median_s']:.2f} s (cost {f.cost:.6g}), SciPy "
        f"{s['median_s']:.2f} s (cost {s['cost']:.6g})")  # fmt: skip
    return out


#: The whole-process cases, the two ends of a Fig. 2-sized fit: 3 shapes x 150 points with psi_c
#: and lambda_k free, and 8 shapes x 200 points with eta_c free too (the in-process problem above).
WP_CASES = {
    "small": ((0.4, 0.6, 0.8), 150, {"psi_c": 1.05, "lambda_k": 4.2},
              {"psi_c": (0.1, 0.85, 2.0), "lambda_k": (1.0, 5.5, 20.0)}),
    "large": (RGS, 200, TRUTH, {"psi_c": (0.1, 0.85, 2.0), "lambda_k": (1.0, 5.5, 20.0),
                                "eta_c": (0.1, 0.746, 0.75)}),  # eta < 1 for r_g <= 0.9
}  # fmt: skip
#: The peer's solve_ivp settings, loosest first: it runs at the first whose optimum agrees with
#: jamctl's to 1e-7 relative.
WP_PEER = (("DOP853", "1e-8"), ("DOP853", "1e-10"), ("LSODA", "1e-10"), ("DOP853", "1e-12"))


def whole_process(repeats: int, say) -> dict:
    """What a user waits for: ``jamctl calibrate`` (CLI, with fit.png) and ``jamctl.calibrate``
    (API, ``figure=False``) as whole processes against the standalone SciPy script
    (``scripts/scipy_calibrate.py``: NumPy and SciPy only), alternated, on the same CSV file."""
    return {name: _whole_process_case(*case, repeats, say) for name, case in WP_CASES.items()}


def _whole_process_case(rgs, points, truth, free, repeats, say) -> dict:
    import csv
    import json
    import tempfile

    from jamctl.bench.startup import PY, _jamctl, _pair, _pair_ratios, _peer, _timed

    with tempfile.TemporaryDirectory(prefix="jamctl-bench-calibrate-") as tmp:
        tmp = Path(tmp)
        with open(tmp / "curves.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["rg", "gamma", "tau_cr_ratio", "sigma"])
            for rg, g, y in synthetic(points, 0, rgs, truth):
                w.writerows([rg, repr(float(a)), repr(float(b)), SIGMA] for a, b in zip(g, y))
        lines = "\n".join(f"{k} = [{lo}, {st}, {hi}]" for k, (lo, st, hi) in free.items())
        scene = tmp / "calib.toml"
        scene.write_text(
            'description = "Eq. (5) constants from tau_cr/tau_cr^s curves"\n'
            'kind = "calibrate"\n\n[parameters]\nnormal_stress_coupling = false\n\n'
            f'[calibrate.free]\n{lines}\n\n[[data]]\nkind = "critical_curve"\n'
            'file = "curves.csv"\n'
        )  # fmt: skip
        cli = _jamctl("calibrate", str(scene), "--out", str(tmp / "o"), "--overwrite", "--quiet")
        code = (
            "import json, jamctl; r = jamctl.calibrate(SCENE, figure=False); "
            "print(json.dumps({k: v['value'] for k, v in r.data['parameters'].items()}))"
        )
        api = [PY, "-c", code.replace("SCENE", repr(str(scene)))]
        names = list(free)
        cols = [",".join(str(free[n][i]) for n in names) for i in (1, 0, 2)]
        peer = lambda m, rt: _peer("scipy_calibrate", str(tmp / "curves.csv"),  # noqa: E731
                                   ",".join(names), *cols, m, rt)  # fmt: skip
        ref = json.loads(_timed(api)[1])
        agree = {}
        for m, rt in WP_PEER:
            th = json.loads(_timed(peer(m, rt))[1])["theta"]
            agree[f"{m} {rt}"] = max(abs(th[n] - ref[n]) / abs(ref[n]) for n in names)
            if agree[f"{m} {rt}"] <= 1e-7:
                break
        out = {"problem": f"{len(rgs)} shapes × {points} points, {_free(names)} free, noise "
               f"sd {SIGMA}, p = σ_n", "peer": f"solve_ivp {m} rtol {rt}, least_squares",
               "peer_agreement_by_setting": agree, "jamctl_theta": ref}  # fmt: skip
        for key, cmd in (("cli_with_figure", cli), ("api_without_figure", api)):
            p = _pair(f"calibrate {len(rgs)}x{points} {key}", peer(m, rt), cmd, repeats)
            out[key] = {"scipy_s": p["a_s"], "jamctl_s": p["b_s"],
                        "ratio_scipy_over_jamctl": p["a_s"] / p["b_s"],
                        "ratio_pair_quartiles": _pair_ratios(p["a_runs"], p["b_runs"]),
                        "aim": ">= 4" if key == "cli_with_figure" else ">= 8"}  # fmt: skip
            say(f"calibrate {len(rgs)}x{points} {key}: {out[key]['ratio_scipy_over_jamctl']:.2f}")
    return out
