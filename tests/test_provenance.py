"""Every output says what produced it: one provenance block (versions, every model constant
used, the solver settings), and level keys that keep their exact value."""

from __future__ import annotations

import json
import subprocess
import sys

import casadi
import numpy
import pytest
from conftest import PROBLEMS

import jamctl

VERSIONS = {"jamctl": jamctl.__version__, "casadi": casadi.__version__,
            "numpy": numpy.__version__}  # fmt: skip


def _check(block, **model):
    assert {k: block["produced_by"][k] for k in VERSIONS} == VERSIONS
    m = block["model"]
    assert set(m["eq5_constants"]) == {"lambda_k", "psi_c", "psi_k", "eta_c", "eta_k"}
    assert m["pressure"].startswith(("coupled", "p = sigma_n")) and "rate_magnitude" in m
    for key, value in model.items():
        got = m["eq5_constants"].get(key, m.get(key))
        assert got == pytest.approx(value), (key, got, value)
    assert block["solver"]


def test_simulation_and_critical_outputs_carry_their_model():
    res = jamctl.simulate(jamctl.load_scene(PROBLEMS / "fig4_double_reversal.toml",
                                            accuracy="fast", psi_c=0.8, mu_1=30.0))  # fmt: skip
    _check(res.summary["provenance"], psi_c=0.8, mu_1=30.0, rg=0.6, beta=1.0)
    assert res.summary["provenance"]["solver"]["accuracy"] == "fast"
    crit = jamctl.critical_shear(0.6, (1.1,), mu_s=0.4, normal_stress_coupling=False, eta_k=4.0)
    _check(crit.record["provenance"], mu_s=0.4, eta_k=4.0, normal_stress_coupling=False)
    assert crit.record["provenance"]["solver"]["tol"] == 1e-12


def test_the_critical_table_names_every_constant_and_shape_it_ran():
    """``jamctl critical`` without --json: the table's comment names every model constant (an
    override among them), the solver settings and the versions; r_g as given (1e-20 and
    0.6055 were printed 0.000 and 0.606)."""
    r = subprocess.run([sys.executable, "-m", "jamctl", "critical", "--rg", "0.6055,1e-20",
                        "--set", "psi_c=0.7", "--set", "eta=0.5", "--tol", "1e-10"],
                       capture_output=True, text=True)  # fmt: skip
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    model = lines[1]
    for word in ("mu_s = 0.38", "lambda_k = 5.5", "psi_c = 0.7", "psi_k = 4", "eta_c = 0.746",
                 "eta_k = 4.266", "eta = 0.5 (given)", "rate_magnitude = letter",
                 "tol = 1e-10", "method = newton", f"jamctl {jamctl.__version__}",
                 f"casadi {casadi.__version__}"):  # fmt: skip
        assert word in model, (word, model)
    assert [ln.split()[0] for ln in lines[3:]] == ["0.6055", "1e-20"]


def test_phase_diagram_records_every_constant_it_used(tmp_path):
    """--set psi_c=0.7 changes the boundary, so the output must say so (it recorded only mu_s
    and the coupling)."""
    r = subprocess.run([sys.executable, "-m", "jamctl", "phase-diagram", "--points", "3",
                        "--level-points", "2", "--gamma0-points", "1", "--set", "psi_c=0.7",
                        "--out", str(tmp_path / "pd"), "--quiet"],
                       capture_output=True, text=True)  # fmt: skip
    assert r.returncode == 0, r.stderr
    d = json.loads((tmp_path / "pd" / "phase_diagram.json").read_text())
    _check(d["provenance"], psi_c=0.7, psi_k=4.0, mu_s=0.38)


def test_calibration_protocol_and_export_outputs_carry_their_model(tmp_path):
    fit = jamctl.calibrate(PROBLEMS / "letter_fit.toml")
    prov = fit.data["provenance"]
    _check(prov, normal_stress_coupling=False,
           psi_c=fit.data["parameters"]["psi_c"]["value"])  # fmt: skip
    assert prov["model"]["free"] == ["lambda_k", "psi_c", "eta_c"]
    assert prov["solver"]["bounds"]["eta_c"] == [0.05, 0.76]
    design = jamctl.design_protocol(PROBLEMS / "protocol_unjam.toml")
    _check(design.data["provenance"], rg=0.6)
    assert design.data["provenance"]["solver"]["ipopt"]["tol"] == 1e-8
    ex = jamctl.export(PROBLEMS / "fig4_double_reversal.toml")
    _check(ex.data["provenance"], rg=0.6)


def test_levels_are_keyed_by_their_exact_value():
    """1.222778 and 1.2227781 both used to become "1.22278": one result lost."""
    c = jamctl.critical_shear(0.6, (1.222778, 1.2227781))
    assert set(c.record["gamma_cr"]) == {"1.222778", "1.2227781"}
    assert c.gamma_cr[1.222778] is not None and c.gamma_cr[1.2227781] is None
    a = jamctl.critical_shear(0.6, (1.1, 1.1000001))
    assert a.gamma_cr[1.1] < a.gamma_cr[1.1000001]  # not swapped
    assert jamctl.critical_shear(0.6, levels=1.1).gamma_cr[1.1] == a.gamma_cr[1.1]
    with pytest.raises(jamctl.InputError, match="given twice"):
        jamctl.critical_shear(0.6, (1.1, 1.10))


def test_a_calibration_band_and_its_boundary_come_from_one_model(tmp_path):
    """phase_diagram(uncertainty=calibration.json) drew the boundary with the printed constants
    (peak 1.2452) and the band around the fitted ones (1.2606), under another pressure reading."""
    fit = jamctl.calibrate("letter_fit")  # p = sigma_n, three Eq. (5) constants fitted
    fit.save(tmp_path / "fit")
    cal = tmp_path / "fit" / "calibration.json"
    pd = jamctl.phase_diagram(rg_min=0.4, rg_max=0.8, points=5, level_points=2, gamma0_points=1,
                              uncertainty=cal, samples=20)  # fmt: skip
    m = pd.data["provenance"]["model"]
    assert m["normal_stress_coupling"] is False
    for k, p in fit.data["parameters"].items():
        assert m["eq5_constants"][k] == pytest.approx(p["value"], rel=1e-12), k
    band = pd.table("phase_uncertainty.csv")
    assert list(band["tau_cr_max_ratio"]) == pytest.approx(list(pd.tau_cr_max_ratio), rel=1e-8)
    with pytest.raises(jamctl.InputError, match="contradicts the calibration's"):
        jamctl.phase_diagram(points=3, level_points=2, gamma0_points=1, uncertainty=cal,
                             normal_stress_coupling=True)  # fmt: skip
