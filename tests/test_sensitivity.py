"""Exact sensitivities of the critical-shear answers (issue 15) against central differences of
the solver's own answers, every quantity and every parameter."""

import numpy as np
import pytest

import jamctl
from jamctl.model import equations as model
from jamctl.solvers.critical import Reversal
from jamctl.solvers.sensitivity import PARAMETERS

LEVELS = (1.1, 1.13)


def answers(q) -> dict:
    """tau_cr^max, its strain, tau_cr^min, its strain and gamma_cr by the solver at q."""
    R = Reversal(float(q[0]), float(q[1]), bool(q[2]), tol=1e-13, shape=tuple(q[3:]))
    c = R.critical(LEVELS)
    out = {k: c[k] for k in ("tau_cr_max_ratio", "gamma_at_max", "tau_cr_min_ratio",
                             "gamma_at_min")}  # fmt: skip
    out.update({f"gamma_cr.{lv:g}": c["gamma_cr"][lv] for lv in LEVELS})
    return out


@pytest.mark.parametrize("coupling", [True, False])
@pytest.mark.parametrize("rg", [0.6, -0.5])
def test_sensitivities_against_central_differences(rg, coupling):
    crit = jamctl.critical_shear(rg, LEVELS, normal_stress_coupling=coupling, sensitivities=True)
    sens = crit.sensitivities
    q0 = np.r_[rg, 0.38, float(coupling), model.DEFAULT_SHAPE]
    checked = 0
    for name in ("rg", "mu_s", "lambda_k", "psi_c", "psi_k", "eta_c", "eta_k", "rate_scale"):
        i = PARAMETERS[name]
        h = 1e-5 * max(abs(q0[i]), 0.1)
        qp, qm = q0.copy(), q0.copy()
        qp[i] += h
        qm[i] -= h
        ap, am = answers(qp), answers(qm)
        for quantity, d in sens.items():
            if quantity == "notes" or d[name] is None:
                continue
            fd = (ap[quantity] - am[quantity]) / (2 * h)
            assert d[name] == pytest.approx(fd, rel=1e-6, abs=1e-7), (quantity, name, d[name], fd)
            checked += 1
    assert checked >= 40
    if not coupling:  # tau_cr/tau_cr^s does not depend on mu_s with p = sigma_n
        assert abs(sens["tau_cr_max_ratio"]["mu_s"]) < 1e-12


def test_undefined_derivatives_are_null_with_a_reason():
    # level above tau_cr^max: gamma_cr never reached
    c = jamctl.critical_shear(0.6, (1.5,), sensitivities=True)
    assert all(v is None for v in c.sensitivities["gamma_cr.1.5"].values())
    assert "never reached" in c.sensitivities["notes"]["gamma_cr.1.5"]
    # a level below the jump at the reversal: reached at once
    c = jamctl.critical_shear(0.6, (1.01,), sensitivities=True)
    assert "at once" in c.sensitivities["notes"]["gamma_cr.1.01"]


def test_a_factor_given_directly_replaces_its_constants():
    c = jamctl.critical_shear(0.6, (1.1,), sensitivities=True, lam=0.8)
    assert "lam" in c.sensitivities["tau_cr_max_ratio"]
    assert "lambda_k" not in c.sensitivities["tau_cr_max_ratio"]
