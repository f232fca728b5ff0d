"""The open Eq. (5) (issue 14): constants, factors given directly and the rate-magnitude
convention as parameters of every solver path, with exact derivatives."""

import subprocess
import sys

import casadi as ca
import numpy as np
import pytest
from conftest import PROBLEMS, fiberoripy_steady

import jamctl
from jamctl.errors import InputError
from jamctl.model import equations as model
from jamctl.model import strain

CUSTOM = {"lambda_k": 3.0, "psi_c": 1.2, "psi_k": 2.5, "eta_c": 0.6, "eta_k": 3.0}


def numpy_eq5(rg, c):
    """Eq. (5) in NumPy with constants ``c`` (independent of the CasADi form)."""
    return (
        2 / np.pi * np.arctan(c["lambda_k"] * rg),
        c["psi_c"] * np.exp(-c["psi_k"] * rg**2),
        c["eta_c"] * np.arctan(c["eta_k"] * abs(rg)),
    )


def test_defaults_are_the_printed_constants():
    assert model.SHAPE_CONSTANTS == {
        "lambda_k": 5.5, "psi_c": 0.85, "psi_k": 4.0, "eta_c": 0.746, "eta_k": 4.266
    }  # fmt: skip
    for rg in (-0.8, 0.0, 0.3, 0.6):
        ours = [float(v) for v in model.shape_functions(rg)]
        np.testing.assert_allclose(ours, numpy_eq5(rg, model.SHAPE_CONSTANTS), rtol=1e-15)


@pytest.mark.parametrize("rg", [-0.6, 0.4, 0.9])
def test_custom_constants_against_numpy_and_fiberoripy(rg):
    """Eq. (5) with other constants, and the steady state it gives against a long fiberoripy
    integration with those factors (xi = lambda, C_I = psi/6)."""
    k = model.shape_vector(CUSTOM)
    lam, psi, eta = (float(v) for v in model.shape_functions(rg, k))
    np.testing.assert_allclose([lam, psi, eta], numpy_eq5(rg, CUSTOM), rtol=1e-15)
    A = fiberoripy_steady(lam, psi)
    a = strain.steady_state(rg, 1.0, shape=k)
    np.testing.assert_allclose(a, [A[0, 0], A[1, 1], A[0, 1]], atol=1e-8)


def test_factors_given_directly_equal_eq5_at_the_same_values():
    """lam, psi, eta given as numbers reproduce Eq. (5) where they equal its values (r_g = 0.6):
    the whole critical-shear answer, steady state included (continuation in lambda)."""
    lam, psi, eta = (float(v) for v in model.shape_functions(0.6))
    ref = jamctl.critical_shear(0.6, (1.1,))
    for keys in ({"lam": lam}, {"psi": psi}, {"eta": eta}, {"lam": lam, "psi": psi, "eta": eta}):
        c = jamctl.critical_shear(0.6, (1.1,), **keys)
        assert c.tau_cr_max_ratio == pytest.approx(ref.tau_cr_max_ratio, rel=1e-11)
        assert c.gamma_cr[1.1] == pytest.approx(ref.gamma_cr[1.1], rel=1e-9)
    # given directly, lambda does not follow r_g: psi and eta still do
    c = jamctl.critical_shear([0.5, 0.6], (), lam=lam)
    assert c[1].tau_cr_max_ratio == pytest.approx(ref.tau_cr_max_ratio, rel=1e-11)


def test_rate_magnitude_is_a_psi_scaling():
    """sqrt(D':D') = |gamma_dot|/sqrt(2): the same as psi_c / sqrt(2) in homogeneous flow."""
    a = jamctl.critical_shear(0.6, (1.1,), rate_magnitude="frobenius")
    b = jamctl.critical_shear(0.6, (1.1,), psi_c=0.85 / np.sqrt(2))
    assert a.tau_cr_max_ratio == pytest.approx(b.tau_cr_max_ratio, rel=1e-12)
    assert a.gamma_cr[1.1] == pytest.approx(b.gamma_cr[1.1], rel=1e-10)
    assert abs(a.tau_cr_max_ratio - jamctl.critical_shear(0.6).tau_cr_max_ratio) > 1e-3


def test_every_shape_entry_has_an_exact_derivative():
    """d F / d shape and d tau_cr / d shape (symbolic) against central differences, for every
    entry of the shape vector, at a flowing state with overrides off and on."""
    fn = strain.strain_functions("planar")
    q = ca.SX.sym("q", strain.Q_SIZE)
    a = ca.SX.sym("a", 3)
    out = ca.vertcat(fn.rate(a, 1.0, q), fn.tau_cr(a, 1.0, q))
    J = ca.Function("J", [a, q], [ca.jacobian(out, q)])
    f = ca.Function("f", [a, q], [out])
    a0 = np.array([0.55, 0.2, -0.12])
    for over in ({}, {"lambda": 0.7, "psi": 0.3, "eta": 0.5}):
        q0 = np.r_[0.6, 0.38, 1.0, model.shape_vector(CUSTOM, over)]
        Jx = np.array(J(a0, q0))
        for j in range(3, strain.Q_SIZE):
            h = 1e-6 * max(1.0, abs(q0[j]))
            e = np.zeros_like(q0)
            e[j] = h
            fd = (np.array(f(a0, q0 + e)) - np.array(f(a0, q0 - e))).ravel() / (2 * h)
            np.testing.assert_allclose(Jx[:, j], fd, rtol=1e-7, atol=1e-9)
            if j in (3, 4, 5, 6, 7):  # the constants matter exactly when not overridden
                assert (np.abs(Jx[:, j]).max() > 0) == (not over)


def test_scene_keys_reach_the_simulation(write_scene):
    """A scene with other Eq. (5) constants runs; its tau_cr^s is that of the strain model with
    the same constants; the summary lists them."""
    text = """
description = "other grains"
[parameters]
rg = 0.6
psi_c = 1.2
lambda_k = 3.0
[loading]
levels = [1.3]
reversal_times = [0.0]
t_end = 100.0
"""
    res = jamctl.simulate(jamctl.load_scene(write_scene(text)))
    a = strain.steady_state(0.6, -1.0, shape=model.shape_vector({"psi_c": 1.2, "lambda_k": 3.0}))
    k = model.shape_vector({"psi_c": 1.2, "lambda_k": 3.0})
    tau_s = strain.critical_shear(a, -1.0, 0.6, 0.38, True, shape=k)
    assert res.summary["tau_cr_s"] == pytest.approx(tau_s, rel=1e-14)
    assert res.summary["parameters"]["psi_c"] == 1.2


def test_bad_model_keys_are_one_line_errors(write_scene):
    with pytest.raises(InputError, match=r"parameters.lam: 1.5 .*\[-1, 1\]"):
        jamctl.critical_shear(0.6, lam=1.5)
    with pytest.raises(InputError, match="parameters.rate_magnitude"):
        jamctl.critical_shear(0.6, rate_magnitude="sqrt")
    with pytest.raises(InputError, match="unknown; allowed: lambda_k"):
        jamctl.critical_shear(0.6, lambda_c=1.0)
    r = subprocess.run(
        [sys.executable, "-m", "jamctl.cli", "critical", "--rg", "0.6", "--set", "psi_c=-1"],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "parameters.psi_c" in r.stderr


def test_cli_critical_and_export_take_the_keys(tmp_path):
    import json

    r = subprocess.run(
        [sys.executable, "-m", "jamctl.cli", "critical", "--rg", "0.6", "--json",
         "--set", "psi_c=1.2", "--set", "rate_magnitude=frobenius"],
        capture_output=True, text=True, check=True,
    )  # fmt: skip
    got = json.loads(r.stdout)[0]["tau_cr_max_ratio"]
    want = jamctl.critical_shear(0.6, psi_c=1.2 / np.sqrt(2)).tau_cr_max_ratio
    assert got == pytest.approx(want, rel=1e-12)
    scene = jamctl.load_scene(PROBLEMS / "fig4_double_reversal.toml", eta_c=0.5)
    man = jamctl.export(scene, check=True)
    assert man["parameter_order"]["shape_values"]["eta_c"] == 0.5
    assert man["check"]["passed"]
