"""The admissible set (jamctl/model/admissible.py), checked on every path that takes parameters:
scene files, --set, API keywords, calibration bounds, uncertainty draws; and along computed
paths (p > 0, tau_cr > 0). Inside the set every output is finite and admissible; outside, one
line and exit 2 (inputs) or 3 (a solve finds it), never exit 0 with an impossible number."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from conftest import PROBLEMS
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import jamctl
from jamctl.errors import InadmissibleError, InputError, SolverError
from jamctl.model import admissible
from jamctl.model.equations import shape_vector


def cli(*args):
    return subprocess.run([sys.executable, "-m", "jamctl", *map(str, args)], capture_output=True,
                          text=True, timeout=300)  # fmt: skip


def one_line(r, status):
    assert r.returncode == status, (r.returncode, r.stdout, r.stderr)
    assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr, r.stderr
    return r.stderr


def test_factors_outside_the_set_are_named():
    assert admissible.violation(0.6, shape_vector()) is None
    why = admissible.violation(0.6, shape_vector({"eta_c": 1.5}))
    assert why.startswith("eta = 1.79752") and "eta_c = 1.5" in why and "0 <= eta < 1" in why
    assert "lam = -1.2 given" in admissible.violation(0.1, shape_vector(overrides={"lambda": -1.2}))
    # over a range of shapes the largest |r_g| decides eta (monotone)
    admissible.check_range(-0.5, 0.5, shape_vector({"eta_c": 0.8}), "x")
    with pytest.raises(InputError, match="r_g = 0.95"):
        admissible.check_range(0.05, 0.95, shape_vector({"eta_c": 0.8}), "x")


def test_negative_pressure_after_the_reversal_is_exit_3():
    """mu_s = 100: p_cr = 1/(1 + (2/3) eta mu_s s A_xy) < 0 right after the reversal; this
    used to exit 0 with tau_cr^max/tau_cr^s = -1.35."""
    for rgs in ("0.6", "0.6,0.5"):  # the one-shape and the batch path
        err = one_line(cli("critical", "--rg", rgs, "--set", "mu_s=100"), 3)
        assert err.startswith("jamctl: inadmissible: ") and "mu_s=100" in err
    with pytest.raises(InadmissibleError, match="tau_cr = -"):
        jamctl.critical_shear(0.6, mu_s=100.0)
    # the uncoupled reading has p = sigma_n: admissible, finite
    c = jamctl.critical_shear(0.6, mu_s=100.0, normal_stress_coupling=False)
    assert 1 < c.tau_cr_max_ratio < 2


def test_inadmissible_eta_is_refused_on_every_entry(write_scene):
    err = one_line(cli("critical", "--rg", "0.6", "--set", "eta_c=1.5"), 2)
    assert "eta = 1.79752" in err
    one_line(cli("run", PROBLEMS / "fig4_double_reversal.toml", "--out", "never", "--set",
                 "eta_c=1.5"), 2)  # fmt: skip
    with pytest.raises(InputError, match="eta"):
        jamctl.load_scene(PROBLEMS / "fig4_double_reversal.toml", eta_c=1.5)
    with pytest.raises(InputError, match="phase_diagram: eta"):
        jamctl.phase_diagram(rg_max=0.95, eta_c=0.9, points=3, level_points=2, gamma0_points=1)
    band = write_scene('description = "b"\n[parameters]\neta_c = 0.8\n[initial]\nband_width = '
                       "0.2\nband_rg = 0.95\n[loading]\nlevels = [1.3]\nreversal_times = [0.0]\n"
                       "t_end = 10.0\n")  # fmt: skip
    with pytest.raises(InputError, match="initial.band_rg: eta"):
        jamctl.load_scene(band)


@pytest.mark.parametrize(
    "free, what",
    [
        ("{mu_s=[-1,-0.5,1]}", "calibrate.free.mu_s[0]: -1 is out of range"),
        ("{lam=[-5,3,5]}", "calibrate.free.lam[0]: -5 is out of range"),
        ("{eta_c=[0.1,2,5]}", "the bounds reach an inadmissible model at eta_c = 5"),
    ],
)
def test_calibration_bounds_outside_the_set_are_refused(tmp_path, free, what):
    r = cli("calibrate", PROBLEMS / "letter_fit.toml", "--out", tmp_path / "o", "--set",
            f"calibrate.free={free}")  # fmt: skip
    assert what in one_line(r, 2)
    assert not (tmp_path / "o").exists()


def test_uncertainty_is_truncated_to_the_set_and_the_cut_reported(tmp_path):
    unc = tmp_path / "u.toml"
    unc.write_text("[uncertainty]\neta_c = [0.746, 0.2]\nmu_s = [0.38, 0.2]\n")
    pd = jamctl.phase_diagram(rg_min=0.3, rg_max=0.9, points=4, level_points=2, gamma0_points=1,
                              uncertainty=unc, samples=30)  # fmt: skip
    u = pd.data["uncertainty"]
    assert u["samples"] == 30 and 0 < u["truncated_mass"] < 0.5
    q = np.array(pd.table("phase_uncertainty.csv")["sample_q025"], float)
    assert np.all(np.isfinite(q)) and np.all(q > 0)
    unc.write_text("[uncertainty]\neta_c = [1.2, 0.01]\n")
    with pytest.raises(InputError, match="the mean is outside the admissible set"):
        jamctl.phase_diagram(points=3, level_points=2, gamma0_points=1, uncertainty=unc)


@pytest.mark.parametrize(
    "doc, what",
    [
        ({"parameters": {"psi_c": {"value": 0.8, "stderr": -0.1}}, "correlation": [[1.0]]},
         "stderr: -0.1 is out of range"),
        ({"parameters": {"psi_c": {"value": 0.8, "stderr": 0.1},
                         "eta_c": {"value": 0.7, "stderr": 0.1}},
          "correlation": [[1.0, 0.5], [0.4, 1.0]]}, "symmetric"),
        ({"parameters": {"psi_c": {"value": 0.8, "stderr": 0.1},
                         "eta_c": {"value": 0.7, "stderr": 0.1}},
          "correlation": [[1.0, 1.0], [1.0, -1.0]]}, "unit diagonal"),
        ({"parameters": {"psi_c": {"value": 0.8, "stderr": 0.1},
                         "eta_c": {"value": 0.7, "stderr": 0.1},
                         "mu_s": {"value": 0.4, "stderr": 0.1}},
          "correlation": [[1, 0.9, -0.9], [0.9, 1, 0.9], [-0.9, 0.9, 1]]}, "semi-definite"),
        ({"parameters": {"psi_c": {"value": 0.8}}, "correlation": [[1.0]]}, "stderr: missing"),
        ({"nothing": 1}, "parameters: missing"),
    ],
)  # fmt: skip
def test_calibration_json_is_validated_before_use(tmp_path, doc, what):
    f = tmp_path / "calibration.json"
    f.write_text(json.dumps(doc))
    r = cli("phase-diagram", "--points", "3", "--level-points", "2", "--gamma0-points", "1",
            "--uncertainty", f, "--out", tmp_path / "o")  # fmt: skip
    assert what in one_line(r, 2)


def test_binary_and_nan_uncertainty_files_are_refused(tmp_path):
    f = tmp_path / "calibration.json"
    f.write_bytes(b"\x89PNG\r\n\x1a\n\x00\xff\xfe")
    assert "not UTF-8" in one_line(cli("phase-diagram", "--uncertainty", f, "--out", "x"), 2)
    f.write_text('{"parameters": {"psi_c": {"value": NaN, "stderr": 0.1}}, "correlation": [[1]]}')
    assert "value: nan is not allowed" in one_line(
        cli("phase-diagram", "--uncertainty", f, "--out", tmp_path / "o"), 2
    )


# ---- property: inside the set finite and admissible, outside a one-line refusal ------------
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    # near-spheres too: the curve is flat to round-off below |r_g| = 1e-10 (coupled, it goes
    # as r_g^2) or 1e-6 (uncoupled, r_g^3); hypothesis found 'no bracket' at 1.4e-10 uncoupled
    rg=st.one_of(st.floats(-0.95, -1e-3), st.floats(1e-3, 0.95), st.floats(-1e-3, 1e-3)),
    mu_s=st.floats(0.05, 20.0),
    eta_c=st.floats(0.0, 2.0),
    psi_c=st.floats(0.05, 3.0),
    coupling=st.booleans(),
)
def test_property_critical_shear_never_returns_an_impossible_number(rg, mu_s, eta_c, psi_c,
                                                                    coupling):  # fmt: skip
    keys = {"eta_c": eta_c, "psi_c": psi_c}
    inside = admissible.violation(rg, shape_vector(keys)) is None
    try:
        c = jamctl.critical_shear(rg, (1.1,), mu_s=mu_s, normal_stress_coupling=coupling, **keys)
    except InputError as e:
        assert not inside and "eta" in str(e) and "\n" not in str(e)
        return
    except InadmissibleError as e:  # a path with p <= 0: only where the coupling allows it
        assert inside and coupling and "\n" not in str(e)
        return
    assert inside
    for x in (c.tau_cr_max_ratio, c.tau_cr_0_ratio, c.tau_cr_min_ratio):
        assert x is None or (math.isfinite(x) and x > 0)
    assert c.tau_cr_max_ratio >= c.tau_cr_0_ratio - 1e-9


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    rg=st.one_of(st.floats(-0.9, -0.05), st.floats(0.05, 0.9)),
    mu_s=st.floats(0.1, 5.0),
    eta_c=st.floats(0.2, 1.6),
    level=st.floats(1.02, 1.6),
    coupling=st.booleans(),
)
def test_property_a_simulation_never_reports_an_impossible_number(rg, mu_s, eta_c, level,
                                                                  coupling):  # fmt: skip
    """Inside the set a run's outputs are finite and admissible (tau_cr^s > 0, tr A = 1,
    0 <= jammed fraction <= 1); outside it is refused in one line before any solve."""
    inside = admissible.violation(rg, shape_vector({"eta_c": eta_c})) is None
    over = {"loading.levels": [level], "loading.reversal_times": [0.0], "loading.t_end": 200.0}
    try:
        scene = jamctl.load_scene("fig4_double_reversal", over, rg=rg, mu_s=mu_s, eta_c=eta_c,
                                  normal_stress_coupling=coupling, accuracy="fast")  # fmt: skip
        res = jamctl.simulate(scene)
    except InputError as e:
        assert not inside and "eta" in str(e) and "\n" not in str(e)
        return
    except SolverError as e:  # no positive pressure: only the coupling can do that
        assert inside and coupling and "\n" not in str(e)
        return
    assert inside
    s, case = res.summary, res[0]
    assert s["tau_cr_s"] > 0 and np.all(np.isfinite(case.shear_rate))
    assert np.allclose(np.trace(case.A, axis1=1, axis2=2), 1.0, atol=1e-8)
    assert np.all((case.jammed_fraction >= 0) & (case.jammed_fraction <= 1))
    assert np.all(case.tau_cr_ratio > 0)


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    lo=st.floats(-0.9, 0.5),
    width=st.floats(0.1, 0.45),
    eta_c=st.floats(0.1, 1.6),
    psi_c=st.floats(0.1, 2.0),
    coupling=st.booleans(),
)
def test_property_a_phase_diagram_never_reports_an_impossible_number(lo, width, eta_c, psi_c,
                                                                     coupling):  # fmt: skip
    """Inside the set (every shape of the range admissible) the boundary is finite and positive
    and every strain at jamming is finite and >= 0 or absent (NaN: the flow goes on); a range
    that leaves the set is refused in one line."""
    hi = lo + width
    keys = {"eta_c": eta_c, "psi_c": psi_c}
    grid = np.linspace(lo, hi, 41)
    inside = all(admissible.violation(r, shape_vector(keys)) is None for r in grid)
    try:
        pd = jamctl.phase_diagram(rg_min=lo, rg_max=hi, points=3, level_points=2,
                                  gamma0_points=1, normal_stress_coupling=coupling,
                                  **keys)  # fmt: skip
    except InputError as e:
        assert not inside and "eta" in str(e) and "\n" not in str(e)
        return
    except InadmissibleError as e:  # p <= 0 along a path: only where the coupling allows it
        assert inside and coupling and "\n" not in str(e)
        return
    assert inside
    tmax = np.asarray(pd.tau_cr_max_ratio, float)
    assert np.all(np.isfinite(tmax)) and np.all(tmax > 0)
    g = np.asarray(pd.gamma_cr, float)
    assert np.all(np.isnan(g) | (g >= 0)) and not np.any(np.isinf(g))


@settings(max_examples=5, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    rg=st.one_of(st.floats(-0.9, -0.1), st.floats(0.1, 0.9)),
    mu_s=st.floats(0.2, 2.0),
    eta_c=st.floats(0.2, 1.6),
)
def test_property_a_protocol_design_says_what_its_verification_found(rg, mu_s, eta_c):
    """A design inside the set is a schedule within the actuator's bounds, finite, whose
    ``verified`` is what its independent simulation found (no jam, the goal reached, the margin
    held, to the scene's slack), or a one-line refusal (an infeasible request); outside the
    set it is refused in one line before IPOPT runs."""
    from jamctl.errors import JamctlError

    inside = admissible.violation(rg, shape_vector({"eta_c": eta_c})) is None
    try:
        scene = jamctl.load_scene("protocol_least_work", rg=rg, mu_s=mu_s, eta_c=eta_c)
        d = jamctl.design_protocol(scene)
    except InputError as e:
        assert "\n" not in str(e)
        assert not inside and "eta" in str(e) or inside
        return
    except JamctlError as e:  # a solver's refusal: one line, only inside the set
        assert inside and "\n" not in str(e)
        return
    assert inside
    p = scene.protocol
    lv = np.abs(d.schedule[:, 1])
    assert np.all(np.isfinite(d.schedule)) and math.isfinite(d.value) and d.value > 0
    assert np.all(lv >= p["level_min"] - 1e-6) and np.all(lv <= p["level_max"] + 1e-6)
    slack = p.get("verify_slack", 1e-3)  # the scene's (settings default 1e-3)
    held = (not d["jammed_in_verification"] and d["min_margin"] >= d["margin"] - slack
            and d["gamma_reached"] >= d["gamma_goal"] * (1 - slack))  # fmt: skip
    assert d.verified == held


@settings(max_examples=3, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mu_s=st.floats(0.2, 2.0), eta_k=st.floats(2.5, 9.0))
def test_property_a_calibration_stays_in_its_bounds_or_refuses_them(mu_s, eta_k):
    """The Letter's targets fitted with other fixed constants: where the free constants' bounds
    stay inside the set (eta_c up to 0.76 at r_g = 0.6), the fitted values lie in the bounds
    with finite statistics and intervals around them, or the fit says in one line why it could
    not start; where they leave the set, one line before any solve."""
    keys = {"eta_c": 0.76, "eta_k": eta_k}
    inside = admissible.violation(0.6, shape_vector(keys)) is None
    try:
        fit = jamctl.calibrate(jamctl.load_scene("letter_fit", mu_s=mu_s, eta_k=eta_k))
    except InputError as e:
        assert not inside and "eta" in str(e) and "\n" not in str(e)
        return
    except SolverError as e:  # e.g. a target the start cannot reach (gamma_cr of a level
        assert inside and "\n" not in str(e)  # never reached): said, in one line
        return
    assert inside
    bounds = {"lambda_k": (0.5, 30.0), "psi_c": (0.05, 5.0), "eta_c": (0.05, 0.76)}
    for name, (lo, hi) in bounds.items():
        p = fit["parameters"][name]
        assert lo <= p["value"] <= hi and math.isfinite(p["value"])
        if p["stderr"] is not None:
            assert p["stderr"] >= 0 and p["ci95"][0] <= p["value"] <= p["ci95"][1]
    assert math.isfinite(fit["reduced_chi2"]) and fit["reduced_chi2"] >= 0
    assert isinstance(fit["status"], str) and "\n" not in fit["status"]
