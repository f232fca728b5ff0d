"""jamctl calibrate (issue 14): recovery of known parameters from data made by the independent
NumPy/SciPy baseline, intervals that cover the truth, identifiability, bounds, multi-start,
targets, exact derivatives, bad data."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import jamctl
from jamctl.bench import baselines
from jamctl.errors import InputError, NotFoundError
from jamctl.io.data import problem_from_scene
from jamctl.solvers import calibration as cal

TRUTH = {"psi_c": 1.05, "lambda_k": 4.2, "eta_c": 0.7}
RGS = (0.3, 0.5, 0.7)
ROOT = Path(__file__).resolve().parents[1]


def write_data(tmp_path, noise=0.0, seed=0, n=40, coupling=False, name="curve.csv"):
    """Critical-shear curves from the SciPy baseline (not jamctl's code path), plus noise."""
    rng = np.random.default_rng(seed)
    lines = ["gamma,tau_cr_ratio,rg,sigma"]
    for rg in RGS:
        g = np.linspace(0.0, 6.0, n)
        t, _ = baselines.reversal_curves(rg, g, TRUTH, coupling=coupling)
        t = t + noise * rng.normal(size=n)
        lines += [
            f"{a!r},{b!r},{rg!r},{max(noise, 1e-3)!r}" for a, b in zip(g.tolist(), t.tolist())
        ]
    (tmp_path / name).write_text("\n".join(lines) + "\n")


def scene(tmp_path, free=None, extra="", data=None, coupling=False, cal_opts=""):
    free = free or {"psi_c": [0.1, 0.85, 2.0], "lambda_k": [1.0, 5.5, 20.0],
                    "eta_c": [0.1, 0.746, 0.8]}  # fmt: skip
    fr = "\n".join(f"{k} = {v}" for k, v in free.items())
    data = data or '[[data]]\nkind = "critical_curve"\nfile = "curve.csv"\n'
    p = tmp_path / "fit.toml"
    p.write_text(
        f'description = "synthetic fit"\nkind = "calibrate"\n[parameters]\n'
        f"normal_stress_coupling = {'true' if coupling else 'false'}\n{extra}\n"
        f"[calibrate]\n{cal_opts}\n[calibrate.free]\n{fr}\n{data}"
    )
    return p


def test_noise_free_recovery(tmp_path):
    write_data(tmp_path)
    res = jamctl.calibrate(scene(tmp_path))
    for k, v in TRUTH.items():
        assert res["parameters"][k]["value"] == pytest.approx(v, rel=1e-6)
    assert res["solver"]["status"].startswith("converged")
    assert not res["identifiability"]["unidentifiable"]
    assert {"calibration.json", "residuals.csv", "fit.png", "fitted.toml"} <= set(res.files)
    quick = jamctl.calibrate(scene(tmp_path), figure=False)  # the same fit, no fit.png
    assert "fit.png" not in quick.files and "calibration.json" in quick.files
    for k in TRUTH:
        assert quick["parameters"][k]["value"] == res["parameters"][k]["value"]
    # tables and figures by name, with or without the suffix; no figure says why
    assert quick.table("residuals")["residual"].tolist() == \
        quick.table("residuals.csv")["residual"].tolist()  # fmt: skip
    assert res.plot("fit").get_size_inches().tolist() == res.plot().get_size_inches().tolist()
    with pytest.raises(NotFoundError, match=r"^calibrate result: no figure \(it was computed "
                       r"with figure=False\)$"):  # fmt: skip
        quick.plot()


def coverage(tmp_path, seeds, noise=2e-3):
    inside = {k: 0 for k in TRUTH}
    for seed in seeds:
        write_data(tmp_path, noise=noise, seed=seed, n=25)
        res = jamctl.calibrate(scene(tmp_path))
        for k, v in TRUTH.items():
            lo, hi = res["parameters"][k]["ci95"]
            inside[k] += lo <= v <= hi
    return inside


def test_intervals_cover_the_truth_few_seeds(tmp_path):
    inside = coverage(tmp_path, range(3))
    assert sum(inside.values()) >= 8, inside  # of 9 (parameter, seed) pairs


@pytest.mark.slow
def test_intervals_cover_the_truth_50_seeds(tmp_path):
    inside = coverage(tmp_path, range(50))
    assert all(n >= 45 for n in inside.values()), inside  # >= 90 % for every parameter


def test_unidentifiable_combination_is_flagged(tmp_path):
    """With p = sigma_n, tau_cr/tau_cr^s does not depend on mu_s (it cancels): a fit that frees
    mu_s must say so, not return an interval."""
    write_data(tmp_path)
    free = {"psi_c": [0.1, 0.85, 2.0], "mu_s": [0.1, 0.5, 1.0]}
    res = jamctl.calibrate(scene(tmp_path, free, "lambda_k = 4.2\neta_c = 0.7"))
    bad = res["identifiability"]["unidentifiable"]
    assert len(bad) == 1 and set(bad[0]["direction"]) == {"mu_s"}
    assert res["parameters"]["mu_s"]["stderr"] is None and res["parameters"]["mu_s"]["ci95"] is None
    # with the pressure coupling mu_s enters, and is then identified
    write_data(tmp_path, coupling=True)
    res = jamctl.calibrate(scene(tmp_path, free, "lambda_k = 4.2\neta_c = 0.7", coupling=True))
    assert not res["identifiability"]["unidentifiable"]
    assert res["parameters"]["mu_s"]["value"] == pytest.approx(0.38, rel=1e-5)


def test_lambda_given_directly_hides_lambda_k(tmp_path):
    write_data(tmp_path)
    free = {"lambda_k": [1.0, 5.5, 20.0], "psi_c": [0.1, 0.85, 2.0]}
    res = jamctl.calibrate(scene(tmp_path, free, extra="lam = 0.6"))
    dirs = [set(c["direction"]) for c in res["identifiability"]["unidentifiable"]]
    assert {"lambda_k"} in dirs
    # its fitted.toml runs: lambda_k, which lam makes inert (and is refused beside it), is
    # written as a comment
    res.save(tmp_path / "o")
    text = (tmp_path / "o" / "fitted.toml").read_text()
    assert "\n# lambda_k = " in text and "\nlam = 0.6" in text
    fitted = jamctl.load_scene(tmp_path / "o" / "fitted.toml")
    assert fitted.parameters.lam == 0.6


def test_bounds_and_multistart(tmp_path):
    write_data(tmp_path)
    free = {"psi_c": [0.1, 0.85, 1.0], "lambda_k": [1.0, 5.5, 20.0], "eta_c": [0.1, 0.746, 0.8]}
    res = jamctl.calibrate(scene(tmp_path, free, cal_opts="starts = 3\nseed = 1"))
    assert res["parameters"]["psi_c"]["value"] == 1.0 and res["parameters"]["psi_c"]["bound_active"]
    assert len(res["starts"]) == 3 and res["solver"]["starts"] == 3
    assert res["starts"][0]["start"] == {"psi_c": 0.85, "lambda_k": 5.5, "eta_c": 0.746}


def test_targets_fit_exactly(tmp_path):
    """One free constant, one target: the fitted model reproduces the target (checked by the
    critical-shear solver at the fitted value)."""
    data = '[[data]]\nkind = "targets"\nrg = 0.6\ntau_cr_max_ratio = [1.19, 0.01]\n'
    data += '[[data]]\nkind = "targets"\nrg = 0.6\n"gamma_cr.1.1" = [0.62, 0.02]\n'
    free = {"psi_c": [0.2, 0.85, 3.0], "eta_c": [0.2, 0.746, 0.8]}
    res = jamctl.calibrate(scene(tmp_path, free, data=data))
    p = {k: v["value"] for k, v in res["parameters"].items()}
    c = jamctl.critical_shear(0.6, (1.1,), normal_stress_coupling=False, **p)
    assert c.tau_cr_max_ratio == pytest.approx(1.19, abs=1e-6)
    assert c.gamma_cr[1.1] == pytest.approx(0.62, abs=1e-6)


def test_residual_jacobian_is_exact(tmp_path):
    """d residuals / d theta (CasADi: rootfinder IFT + CVODES sensitivities; envelope and
    implicit-function theorems for targets) against central differences, every parameter."""
    write_data(tmp_path, n=15)
    g = np.linspace(0.0, 6.0, 12)  # an orientation curve too: the A_p row of the path Jacobian
    ap = baselines.reversal_curves(0.45, g, TRUTH, coupling=True)[1]
    (tmp_path / "ap.csv").write_text("gamma,A_p_ratio,rg,sigma\n" + "".join(
        f"{a!r},{b!r},0.45,0.01\n" for a, b in zip(g.tolist(), ap.tolist())))  # fmt: skip
    data = '[[data]]\nkind = "critical_curve"\nfile = "curve.csv"\n'
    data += '[[data]]\nkind = "orientation_curve"\nfile = "ap.csv"\n'
    data += '[[data]]\nkind = "targets"\nrg = 0.6\ntau_cr_max_ratio = [1.2, 0.01]\n'
    data += 'tau_cr_min_ratio = [0.98, 0.01]\n"gamma_cr.1.1" = [0.5, 0.02]\n'
    # the bounds do not enter the derivative at the start; they stay inside the admissible set
    free = {k: [0.95 * v, v, 1.05 * v] for k, v in
            {"lambda_k": 5.0, "psi_c": 0.9, "psi_k": 3.5, "eta_c": 0.7, "eta_k": 4.0,
             "mu_s": 0.4}.items()}  # fmt: skip
    prob, _ = problem_from_scene(jamctl.load_scene(scene(tmp_path, free, data=data, coupling=True)))
    th = prob.start
    _, J, _ = cal.residuals(prob, th)
    for j in range(len(th)):
        h = 1e-6 * th[j]
        e = np.zeros_like(th)
        e[j] = h
        fd = (cal.residuals(prob, th + e)[0] - cal.residuals(prob, th - e)[0]) / (2 * h)
        np.testing.assert_allclose(J[:, j], fd, rtol=2e-5, atol=1e-6 * np.abs(J[:, j]).max())


def test_fitted_scene_runs(tmp_path):
    write_data(tmp_path)
    res = jamctl.calibrate(scene(tmp_path))
    out = tmp_path / "o"
    res.save(out)
    assert "FITTED" in (out / "fitted.toml").read_text()
    r = subprocess.run(
        [sys.executable, "-m", "jamctl.cli", "run", str(out / "fitted.toml"), "--out",
         str(tmp_path / "run"), "--quiet"], capture_output=True, text=True,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    summ = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summ  # the Fig. 2/3 job of the fitted model on the data's shapes


@pytest.mark.parametrize(
    "csv, match",
    [
        ("gamma,rg,sigma\n0,0.5,0.01\n", "tau_cr_ratio: missing column"),
        ("gamma,tau_cr_ratio,rg,sigma\n0,1,0.5,0.01\n1,nan,0.5,0.01\n", "row 3: nan"),
        (
            "gamma,tau_cr_ratio,rg,sigma\n0,1,0.5,0.01\n2,1,0.5,0.01\n1,1,0.5,0.01\n",
            "not increasing for rg = 0.5",
        ),
        ("gamma,tau_cr_ratio,rg,sigma\n0,1,0.5,0.01\n1,1.02,0.5,0.01\n", "2 points for 3 free"),
        ("gamma,tau_cr_ratio,rg,sigma\n0,1,1.5,0.01\n", "rg: allowed"),
        # finite data the fit cannot weigh: an internal error (inf in calibration.json) once
        (
            "gamma,tau_cr_ratio,rg,sigma\n0,1,0.5,0.01\n0.5,1.05,0.5,0.01\n1,1e300,0.5,0.01\n"
            "1.5,1.1,0.5,0.01\n2,1.1,0.5,0.01\n",
            "residuals .* overflow .* at point 3 of 5",
        ),
        (
            "gamma,tau_cr_ratio,rg,sigma\n0,1,0.5,0.01\n0.5,1.05,0.5,1e-300\n1,1.1,0.5,0.01\n"
            "1.5,1.1,0.5,0.01\n2,1.1,0.5,0.01\n",
            "residuals .* overflow .* at point 2 of 5",
        ),
        # a misspelt sigma column was ignored (every point weighed 1), a blank row was "not a
        # number"
        ("gamma,tau_cr_ratio,rg,sd\n0,1,0.5,0.01\n", "sd: unknown column; allowed: gamma, tau"),
        ("gamma,tau_cr_ratio,rg,sigma\n0,1,0.5,0.01\n\n1,1,0.5,0.01\n", "row 3: blank"),
        # a value under no column (a shifted row) was dropped without a word
        ("gamma,tau_cr_ratio,rg\n0,1,0.5\n1,1.1,0.5,7\n", "row 3: 4 values under 3 columns"),
    ],
)
def test_bad_data_is_a_one_line_error(tmp_path, csv, match):
    (tmp_path / "curve.csv").write_text(csv)
    p = scene(tmp_path)
    with pytest.raises(InputError, match=match):
        jamctl.calibrate(p)
    r = subprocess.run(
        [sys.executable, "-m", "jamctl.cli", "calibrate", str(p), "--out", str(tmp_path / "o")],
        capture_output=True, text=True,
    )  # fmt: skip
    assert r.returncode == 2 and r.stderr.count("\n") == 1
    assert not (tmp_path / "o").exists()


def test_bad_settings_are_one_line_errors(tmp_path):
    write_data(tmp_path)
    with pytest.raises(
        InputError, match="calibrate.free.beta: unknown; allowed: mu_1, H_over_d, mu_s"
    ):
        jamctl.calibrate(scene(tmp_path, {"beta": [0.5, 1.0, 2.0]}))
    with pytest.raises(InputError, match=r"lower <= start <= upper"):
        jamctl.calibrate(scene(tmp_path, {"psi_c": [1.0, 0.5, 2.0]}))
    data = '[[data]]\nkind = "steady_orientation"\nfile = "x.csv"\n'
    with pytest.raises(InputError, match="data\\[0\\].kind"):
        jamctl.calibrate(scene(tmp_path, data=data))


def write_run(tmp_path, what="shear_rate", mu_1=30.0, name="run.csv"):
    """A held reversal from the SciPy baseline (ODE form, LSODA), psi_c = 1.05, mu_1 given."""
    t = np.linspace(5.0, 300.0, 40)
    om, g = baselines.held_run(0.6, 1.1, t, {"psi_c": 1.05}, mu_1=mu_1, rtol=1e-12)
    y = om if what == "shear_rate" else g
    lines = [f"t_hat,{what}"] + [f"{a!r},{b!r}" for a, b in zip(t.tolist(), y.tolist())]
    (tmp_path / name).write_text("\n".join(lines) + "\n")


RUN = '[[data]]\nkind = "time_series"\nfile = "run.csv"\nrg = 0.6\nlevel = 1.1\nsigma = {s}\n'


@pytest.mark.parametrize("what, sigma", [("shear_rate", 1e-5), ("gamma", 1e-4)])
def test_time_series_recovery(tmp_path, what, sigma):
    """mu_1 and psi_c from a run (IDAS with forward sensitivities through the steady state)."""
    write_run(tmp_path, what)
    free = {"psi_c": [0.2, 0.85, 3.0], "mu_1": [5.0, 45.2, 200.0]}
    res = jamctl.calibrate(scene(tmp_path, free, data=RUN.format(s=sigma), coupling=True))
    assert res["parameters"]["psi_c"]["value"] == pytest.approx(1.05, rel=1e-6)
    assert res["parameters"]["mu_1"]["value"] == pytest.approx(30.0, rel=1e-6)


def test_time_series_hd_over_mu1_is_unidentifiable(tmp_path):
    """With beta = 1 every rate scales as (H/d)/mu_1: freeing both is flagged, with the
    direction d ln mu_1 = d ln (H/d)."""
    write_run(tmp_path)
    free = {"mu_1": [5.0, 45.2, 200.0], "H_over_d": [2.0, 10.0, 50.0]}
    res = jamctl.calibrate(scene(tmp_path, free, "psi_c = 1.05", RUN.format(s=1e-5), True))
    bad = res["identifiability"]["unidentifiable"]
    assert len(bad) == 1 and set(bad[0]["direction"]) == {"mu_1", "H_over_d"}
    d = bad[0]["direction"]
    th = {k: v["value"] for k, v in res["parameters"].items()}
    # J diag(theta) v = 0 with v = (1, 1): equal relative changes of mu_1 and H/d
    assert d["mu_1"] == pytest.approx(d["H_over_d"], rel=1e-6)
    assert th["H_over_d"] / th["mu_1"] == pytest.approx(10.0 / 30.0, rel=1e-6)
    assert res["parameters"]["mu_1"]["stderr"] is None


def test_mu_1_without_a_time_series_is_refused(tmp_path):
    write_data(tmp_path)
    with pytest.raises(InputError, match="mu_1 and H_over_d enter time series only"):
        jamctl.calibrate(scene(tmp_path, {"mu_1": [1.0, 45.2, 100.0]}))


def test_steady_orientation_data_and_argmax_check(tmp_path):
    """Steady-state rows (rg, A_xx, A_yy, A_xy) from the SciPy baseline fix psi_c and lambda_k;
    argmax_rg is evaluated at the optimum and reported (a discrete statement, not fitted)."""
    c = {"psi_c": 1.05, "lambda_k": 4.2}
    rows = ["rg,A_xx,A_yy,A_xy"]
    for rg in (0.3, 0.5, 0.7):
        a = [float(x) for x in baselines.steady_state(rg, 1.0, c)]
        rows.append(f"{rg!r},{a[0]!r},{a[1]!r},{a[2]!r}")
    (tmp_path / "steady.csv").write_text("\n".join(rows) + "\n")
    data = '[[data]]\nkind = "orientation_curve"\nfile = "steady.csv"\nsigma = 1e-4\n'
    data += '[[data]]\nkind = "targets"\nrg = 0.6\nargmax_rg = [0.6, [0.5, 0.6, 0.7, 0.8]]\n'
    free = {"psi_c": [0.2, 0.85, 3.0], "lambda_k": [1.0, 5.5, 20.0]}
    res = jamctl.calibrate(scene(tmp_path, free, data=data))
    for k, v in c.items():
        assert res["parameters"][k]["value"] == pytest.approx(v, rel=1e-6)
    chk = res["checks"]["data[1]:argmax_rg"]
    tm = chk["tau_cr_max_ratio"]
    assert chk["model"] == max(tm, key=tm.get) and chk["reproduced"] == (chk["model"] == 0.6)


# ---- statistics that cannot mislead ------------------------------------------------------------
def test_sigma_is_optional_and_relative_weights_do_not_change_the_answer(tmp_path):
    """Without sigma every point weighs 1 and s^2 comes from the residuals (curve_fit's
    convention); a constant sigma with relative weights must give the same optimum and
    intervals (the covariance is invariant to a common scale of the weights)."""
    write_data(tmp_path, noise=2e-3, seed=3)
    lines = (tmp_path / "curve.csv").read_text().splitlines()
    (tmp_path / "nosig.csv").write_text(
        "\n".join([",".join(lines[0].split(",")[:3])] + [",".join(r.split(",")[:3])
                                                          for r in lines[1:]]) + "\n"
    )  # fmt: skip
    free = {"psi_c": [0.1, 0.85, 2.0], "eta_c": [0.1, 0.746, 0.8]}
    a = jamctl.calibrate(
        scene(
            tmp_path,
            free,
            "lambda_k = 4.2",
            data='[[data]]\nkind = "critical_curve"\nfile = "nosig.csv"\n',
        )
    )
    b = jamctl.calibrate(scene(tmp_path, free, "lambda_k = 4.2",
                               data='[[data]]\nkind = "critical_curve"\nfile = "nosig.csv"\n'
                               "sigma = 0.37\n"))  # fmt: skip
    for k in free:
        pa, pb = a["parameters"][k], b["parameters"][k]
        assert pa["value"] == pytest.approx(pb["value"], rel=1e-8)
        assert pa["stderr"] == pytest.approx(pb["stderr"], rel=1e-6) and pa["stderr"] > 0
    assert a["status"] == "ok" and a["p_value"] is None  # relative weights: no chi^2 test
    with pytest.raises(jamctl.InputError, match="has no sigma"):
        jamctl.calibrate(
            scene(
                tmp_path,
                free,
                "lambda_k = 4.2",
                cal_opts="absolute_sigma = true",
                data='[[data]]\nkind = "critical_curve"\nfile = "nosig.csv"\n',
            )
        )


def test_impossible_data_are_a_lack_of_fit_exit_4(tmp_path):
    """A flat curve at 1.5 with absolute sigmas was reported "converged" with a tight interval
    at a residual RMS of 164 sigma."""
    g = np.linspace(0.1, 6.0, 150)
    (tmp_path / "flat.csv").write_text("gamma,tau_cr_ratio,rg,sigma\n"
                                       + "".join(f"{x},1.5,0.6,0.01\n" for x in g))  # fmt: skip
    p = scene(tmp_path, {"psi_c": [0.1, 0.85, 2.0]}, cal_opts="absolute_sigma = true",
              data='[[data]]\nkind = "critical_curve"\nfile = "flat.csv"\n')  # fmt: skip
    r = subprocess.run([sys.executable, "-m", "jamctl", "calibrate", str(p), "--out",
                        str(tmp_path / "o")], capture_output=True, text=True)  # fmt: skip
    assert r.returncode == 4 and "lack of fit: the data contradict the model" in r.stderr
    res = json.loads((tmp_path / "o" / "calibration.json").read_text())
    assert res["status"].startswith("lack of fit") and res["p_value"] < 1e-3
    assert res["reduced_chi2"] > 100


def test_only_the_unidentifiable_parameters_lose_their_intervals(tmp_path):
    write_data(tmp_path, noise=1e-3)
    free = {"psi_c": [0.1, 0.85, 2.0], "mu_s": [0.1, 0.5, 1.0]}  # mu_s cancels with p = sigma_n
    res = jamctl.calibrate(scene(tmp_path, free, "lambda_k = 4.2\neta_c = 0.7"))
    assert res["parameters"]["mu_s"]["stderr"] is None
    ps = res["parameters"]["psi_c"]
    assert ps["stderr"] > 0 and ps["ci95"][0] < TRUTH["psi_c"] < ps["ci95"][1]
    assert res["status"].startswith("unidentifiable: mu_s")
    assert res["correlation"][0][0] == pytest.approx(1.0) and res["correlation"][1][1] is None


def test_few_degrees_of_freedom_and_intervals_beyond_the_bounds_are_flagged():
    res = jamctl.calibrate("letter_fit")  # 3 constants, 4 numbers: 1 dof
    assert res["dof"] == 1 and any("1 degree(s) of freedom" in n for n in res["notes"])
    wide = [k for k, p in res["parameters"].items() if p["ci95_outside_bounds"]]
    assert wide and all(any(k in n for n in res["notes"]) for k in wide)


def test_data_from_python_and_inline_columns(tmp_path):
    g = np.linspace(0.0, 6.0, 40)
    y, _ = baselines.reversal_curves(0.6, g, TRUTH, coupling=False)
    free = {"psi_c": [0.1, 0.85, 2.0], "eta_c": [0.1, 0.746, 0.8]}
    res = jamctl.calibrate(scene(tmp_path, free, "lambda_k = 4.2"),
                           data=[{"kind": "critical_curve", "rg": 0.6, "gamma": g,
                                  "tau_cr_ratio": y}])  # fmt: skip
    assert res["parameters"]["psi_c"]["value"] == pytest.approx(TRUTH["psi_c"], rel=1e-6)
    inline = ('[[data]]\nkind = "critical_curve"\nrg = 0.6\ngamma = '
              f"{g.tolist()}\ntau_cr_ratio = {y.tolist()}\n")  # fmt: skip
    res2 = jamctl.calibrate(scene(tmp_path, free, "lambda_k = 4.2", data=inline))
    assert res2["parameters"]["psi_c"]["value"] == pytest.approx(
        res["parameters"]["psi_c"]["value"], rel=1e-12
    )


def test_columns_inline_are_the_csv_file_and_targets_say_how_to_write_a_level(tmp_path):
    """A data set's columns inline (rg and sigma among them) fit as the same CSV file does
    (an rg list was refused as 'not a finite number'); an unquoted ``gamma_cr.1.1`` (TOML's
    nested tables) and a level <= 1 (reached at the reversal whatever the parameters) are
    refused in words."""
    import csv

    write_data(tmp_path, noise=0.002, seed=3, n=12)
    with open(tmp_path / "curve.csv") as f:
        rows = list(csv.DictReader(f))
    cols = {c: [float(r[c]) for r in rows] for c in rows[0]}
    free = {"psi_c": [0.1, 0.85, 2.0], "eta_c": [0.1, 0.746, 0.8]}
    from_file = jamctl.calibrate(scene(tmp_path, free, "lambda_k = 4.2"), figure=False)
    inline = '[[data]]\nkind = "critical_curve"\n' + "".join(f"{c} = {x}\n" for c, x in
                                                           cols.items())  # fmt: skip
    same = jamctl.calibrate(scene(tmp_path, free, "lambda_k = 4.2", data=inline), figure=False)
    assert same.values == from_file.values
    bad = {"gamma_cr.1.1 = [0.62, 0.005]": r'data\[0\].gamma_cr: a dotted key, which TOML reads '
           r'as nested tables; allowed: the key quoted, e.g. "gamma_cr.1.1"',
           '"gamma_cr.0.9" = [0.1, 0.005]': r"gamma_cr.0.9 \(level\): 0.9 is out of range; "
           "allowed: a finite number > 1"}  # fmt: skip
    for line, msg in bad.items():
        data = f'[[data]]\nkind = "targets"\nrg = 0.6\ntau_cr_max_ratio = [1.19, 0.005]\n{line}\n'
        with pytest.raises(InputError, match=msg):
            jamctl.calibrate(scene(tmp_path, free, data=data))


def test_a_sigma_column_inline_weighs_each_point(tmp_path):
    """``sigma`` given as a column (from Python or inline in the scene) weighs each point; it
    was read as the set's one sigma and refused as 'not a finite number'."""
    g = np.linspace(0.0, 6.0, 40)
    y, _ = baselines.reversal_curves(0.6, g, TRUTH, coupling=False)
    free = {"psi_c": [0.1, 0.85, 2.0], "eta_c": [0.1, 0.746, 0.8]}
    path = scene(tmp_path, free, "lambda_k = 4.2")
    sig = np.linspace(0.01, 0.05, len(g))
    d = {"kind": "critical_curve", "rg": 0.6, "gamma": g, "tau_cr_ratio": y, "sigma": sig}
    res = jamctl.calibrate(path, data=[d], figure=False)
    # each point is weighted by its own sigma: weighted = residual / sigma, one division of the
    # numbers the CSV holds (written at full precision), so equal to its rounding; rtol 1e-9
    # is far above that and far below the 2.6 % between neighbouring sigmas
    rows = res.table("residuals.csv")
    np.testing.assert_allclose(rows["weighted_residual"] * sig, rows["residual"], rtol=1e-9,
                               atol=0)  # fmt: skip
    one = jamctl.calibrate(path, data=[{**d, "sigma": 0.02}], figure=False)  # the set's sigma
    np.testing.assert_allclose(
        one.table("residuals.csv")["weighted_residual"] * 0.02,
        one.table("residuals.csv")["residual"],
        rtol=1e-9,
        atol=0,
    )
    inline = ('[[data]]\nkind = "critical_curve"\nrg = 0.6\ngamma = '
              f"{g.tolist()}\ntau_cr_ratio = {y.tolist()}\nsigma = {sig.tolist()}\n")  # fmt: skip
    res2 = jamctl.calibrate(scene(tmp_path, free, "lambda_k = 4.2", data=inline), figure=False)
    assert res2.values == res.values
    with pytest.raises(InputError, match=r"sigma: allowed: positive numbers"):
        jamctl.calibrate(path, data=[{**d, "sigma": np.zeros(len(g))}], figure=False)


@pytest.mark.parametrize(
    "content, what",
    [
        ("gamma,tau_cr_ratio,rg,sigma\n0.0,1.05,0.6,0.01\n", "every point of rg = 0.6 is at"),
        ("gamma,tau_cr_ratio,rg,sigma\n0.5,-1.0,0.6,0.01\n1.0,1.1,0.6,0.01\n", "ratios > 0"),
        ("gamma,gamma,tau_cr_ratio,rg,sigma\n0.5,0.5,1.1,0.6,0.01\n", "the column appears twice"),
        ("gamma,tau_cr_ratio,rg,sigma\n0.5,1.1,0.6,0.01\n".encode("utf-16"), "not UTF-8"),
        ("gamma,tau_cr_ratio,rg,sigma\n0.5,1.1,0.6,0.01\n1.0,x" + "9" * 140000 + ",0.6,0.1\n",
         "not a CSV file"),
    ],
)  # fmt: skip
def test_bad_data_files_are_one_line(tmp_path, content, what):
    f = tmp_path / "curve.csv"
    f.write_bytes(content if isinstance(content, bytes) else content.encode())
    with pytest.raises(jamctl.InputError, match=what):
        jamctl.calibrate(scene(tmp_path, {"psi_c": [0.1, 0.85, 2.0]}))


def test_data_files_with_bom_and_blank_tail_read_fine_dirs_and_fifos_refused(tmp_path):
    g = np.linspace(0.1, 6.0, 20)
    y, _ = baselines.reversal_curves(0.6, g, TRUTH, coupling=False)
    body = "gamma,tau_cr_ratio,rg,sigma\n" + "".join(f"{a},{b},0.6,0.01\n" for a, b in zip(g, y))
    (tmp_path / "curve.csv").write_bytes(b"\xef\xbb\xbf" + body.encode() + b"\n\n")
    jamctl.calibrate(scene(tmp_path, {"psi_c": [0.1, 0.85, 2.0]}, "lambda_k = 4.2\neta_c = 0.7"))
    (tmp_path / "curve.csv").unlink()
    (tmp_path / "curve.csv").mkdir()
    with pytest.raises(jamctl.InputError, match="not a regular file"):
        jamctl.calibrate(scene(tmp_path, {"psi_c": [0.1, 0.85, 2.0]}))
    (tmp_path / "curve.csv").rmdir()
    os.mkfifo(tmp_path / "curve.csv")
    with pytest.raises(jamctl.InputError, match="not a regular file"):
        jamctl.calibrate(scene(tmp_path, {"psi_c": [0.1, 0.85, 2.0]}))


def test_targets_out_of_reach_are_a_lack_of_fit_whatever_the_weighting(tmp_path):
    """A target no constant within the bounds reaches, with relative weights (no chi-square
    test there): its tolerance is absolute, so the fit says the data contradict the model and
    exits 4; a target missed by 1-3 tolerances is a note, as the Letter fit's gamma_cr are."""
    data = ('[[data]]\nkind = "targets"\nrg = 0.6\ntau_cr_max_ratio = [3.0, 0.01]\n'
            '"gamma_cr.1.1" = [0.62, 0.02]\n')  # fmt: skip
    p = scene(tmp_path, {"psi_c": [0.2, 0.85, 3.0]}, data=data)
    r = subprocess.run([sys.executable, "-m", "jamctl", "calibrate", str(p), "--out",
                        str(tmp_path / "o")], capture_output=True, text=True)  # fmt: skip
    assert r.returncode == 4, r.stderr
    assert "lack of fit: target data[0]:tau_cr_max_ratio@rg=0.6 is not reached" in r.stderr
    res = json.loads((tmp_path / "o" / "calibration.json").read_text())
    miss = {m["label"]: m for m in res["targets_outside_tolerance"]}
    m = miss["data[0]:tau_cr_max_ratio@rg=0.6"]
    assert m["model"] < 3.0 - 3 * 0.01 and m["tolerances_off"] < -3
    assert m["model"] == pytest.approx(
        jamctl.critical_shear(0.6, (1.1,), normal_stress_coupling=False,
                              psi_c=res["parameters"]["psi_c"]["value"]).tau_cr_max_ratio,
        rel=1e-8)  # fmt: skip
    r = subprocess.run([sys.executable, "-m", "jamctl", "calibrate",
                        str(ROOT / "problems" / "letter_fit.toml"), "--out", str(tmp_path / "l")],
                       capture_output=True, text=True)  # fmt: skip
    assert r.returncode == 0, r.stderr
    res = json.loads((tmp_path / "l" / "calibration.json").read_text())
    off = [m["tolerances_off"] for m in res["targets_outside_tolerance"]]
    assert res["status"] == "ok" and off and all(1 < abs(x) <= 3 for x in off)
    assert sum("jamctl: note: target" in line for line in r.stderr.splitlines()) == len(off)


def test_a_time_series_idas_cannot_follow_is_a_solver_failure(tmp_path):
    """level = 1e6: IDAS fails at once (IDA_CONV_FAIL); that was an internal error (a CasADi
    RuntimeError through the Jacobian's wrapper), now a solver failure naming the series."""
    t = [10.0 * k for k in range(1, 11)]
    p = tmp_path / "ts.toml"
    p.write_text('description = "ts"\nkind = "calibrate"\n[parameters]\nrg = 0.6\n'
                 "[calibrate.free]\nmu_1 = [5.0, 45.2, 200.0]\n[[data]]\n"
                 f'kind = "time_series"\nrg = 0.6\nlevel = 1e6\nt_hat = {t}\n'
                 f"shear_rate = {[0.02] * 10}\n")  # fmt: skip
    with pytest.raises(
        jamctl.SolverError, match=r"IDAS could not integrate the run at level 1e\+06"
    ):
        jamctl.calibrate(p)
    # the command says so in one line: IDAS' failed step and CasADi's dump of every input the
    # error passed through (15 lines) once came before it
    r = subprocess.run([sys.executable, "-m", "jamctl", "calibrate", str(p), "--out",
                        str(tmp_path / "o")], capture_output=True, text=True)  # fmt: skip
    assert r.returncode == 3 and len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_a_fit_without_degrees_of_freedom_says_why_it_has_no_intervals(tmp_path):
    """One point, one free constant: no intervals because there is no degree of freedom (not
    "unidentifiable"), and the status does not claim the fit passes through the data when a
    bound holds it off."""
    from jamctl.jobs.calibrate import no_interval

    t, _ = baselines.reversal_curves(0.5, np.array([1.0]), TRUTH, coupling=False)
    row = f"1.0,{float(t[0])!r},0.5,0.001"
    (tmp_path / "curve.csv").write_text(f"gamma,tau_cr_ratio,rg,sigma\n{row}\n")
    fixed = "lambda_k = 4.2\neta_c = 0.7"
    free = jamctl.calibrate(scene(tmp_path, {"psi_c": [0.1, 0.85, 2.0]}, fixed), figure=False)
    held = jamctl.calibrate(scene(tmp_path, {"psi_c": [0.1, 0.85, 0.9]}, fixed), figure=False)
    for res in (free, held):
        assert res["dof"] == 0 and res["parameters"]["psi_c"]["stderr"] is None
        assert not res["identifiability"]["unidentifiable"]
        assert no_interval(res.data, "psi_c") == "no degrees of freedom"
        assert res["status"].startswith("no degrees of freedom (1 data point for 1 free")
    assert free["parameters"]["psi_c"]["value"] == pytest.approx(TRUTH["psi_c"], rel=1e-6)
    assert "bound" not in free["status"]
    assert held["parameters"]["psi_c"]["bound_active"]
    worst = float(held["status"].rsplit(" ", 1)[1])  # "... the largest weighted residual X"
    assert "at a bound: psi_c" in held["status"] and worst > 1


def test_a_parameter_at_its_bound_is_noted_beside_its_interval(tmp_path):
    """The truth (psi_c = 1.05) beyond the upper bound 0.9: the fit stops there, and its
    interval (of an interior optimum) comes with a note saying so."""
    write_data(tmp_path, noise=1e-3)
    fixed = "lambda_k = 4.2\neta_c = 0.7"
    res = jamctl.calibrate(scene(tmp_path, {"psi_c": [0.1, 0.85, 0.9]}, fixed), figure=False)
    p = res["parameters"]["psi_c"]
    assert p["bound_active"] and p["value"] == pytest.approx(0.9) and p["stderr"] > 0
    assert any(n.startswith("psi_c = 0.9 is at its bound") for n in res["notes"])
    inside = jamctl.calibrate(scene(tmp_path, {"psi_c": [0.1, 0.85, 2.0]}, fixed), figure=False)
    assert not any("at its bound" in n for n in inside["notes"])


def test_parameters_at_extreme_scales_fail_in_one_line_without_lapack_output(tmp_path):
    """mu_s free in [1e-300, 1e-100] (p = sigma_n: mu_s cancels, and its derivative at 1e-200
    overflows J^T J): LAPACK printed 'On entry to DLASCL parameter number 4 had an illegal
    value' eight times and numpy's LinAlgError reached the user as an internal error."""
    bounds = "calibrate.free.mu_s=[1e-300, 1e-200, 1e-100]"
    r = subprocess.run([sys.executable, "-m", "jamctl", "calibrate", "letter_fit", "--out",
                        str(tmp_path / "o"), "--set", bounds],
                       capture_output=True, text=True, timeout=300)  # fmt: skip
    assert r.returncode == 3, r.stderr
    assert r.stdout == ""
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "the residuals' Jacobian is not finite (or J^T J overflows) at " \
        "lambda_k = " in lines[0], r.stderr  # fmt: skip
