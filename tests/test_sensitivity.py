"""Exact sensitivities of the critical-shear answers (issue 15) against central differences of
the solver's own answers, every quantity and every parameter."""

import numpy as np
import pytest
from conftest import PROBLEMS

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


def _held(params):
    """gamma and t at the margin of the Fig. 4 1.1 hold (coupled) by the strain-space solver."""
    from jamctl.model import strain
    from jamctl.solvers import jamming

    p = dict(params)
    rg, mu_s, mu_1, hd = p.pop("rg"), p.pop("mu_s"), p.pop("mu_1"), p.pop("H_over_d")
    rs = p.pop("rate_scale")
    k = list(model.shape_vector(p))
    k[-1] = rs
    a0 = strain.steady_state(rg, -1.0, shape=k)
    ts = strain.critical_shear(a0, -1.0, rg, mu_s, True, shape=k)
    h = jamming.held_reversal(a0, 1.0, 1.1, 900.0, ts, 1e-6, rg, mu_s, mu_1, 1.0, hd, True,
                              shape=k)  # fmt: skip
    return h.gamma_at_margin, h.t_at_margin


def test_held_jam_sensitivities():
    """d gamma_jam/d theta and d t_jam/d theta of the Fig. 4 hold (solver.sensitivities): exact
    scaling laws for mu_1 and H/d (t ~ mu_1/(H/d) at beta = 1), and a 4-point central difference
    of the strain-space solver for the others (gamma to 1e-7; t to 5e-5: the difference itself
    is limited there by gamma_at_margin's Newton noise times dt/dgamma = 1/rate ~ 1e5)."""
    sc = jamctl.load_scene(PROBLEMS / "fig4_double_reversal.toml", sensitivities=True)
    held = jamctl.simulate(sc)["1.1"].summary["held"]
    sg, st = held["sensitivities"]["gamma_at_margin"], held["sensitivities"]["t_at_margin"]
    t = held["t_at_margin"]
    assert st["mu_1"] == pytest.approx(t / 45.2, rel=1e-9) and sg["mu_1"] == 0.0
    assert st["H_over_d"] == pytest.approx(-t / 10.0, rel=1e-9) and sg["H_over_d"] == 0.0
    base = {"rg": 0.6, "mu_s": 0.38, "mu_1": 45.2, "H_over_d": 10.0, "lambda_k": 5.5,
            "psi_c": 0.85, "eta_c": 0.746, "rate_scale": 1.0}  # fmt: skip
    for name in ("rg", "mu_s", "lambda_k", "psi_c", "eta_c", "rate_scale"):
        h = 1e-3 * base[name]
        v = {}
        for k in (-2, -1, 1, 2):
            p = dict(base)
            p[name] += k * h
            v[k] = _held(p)
        fd = [(8 * (v[1][i] - v[-1][i]) - (v[2][i] - v[-2][i])) / (12 * h) for i in (0, 1)]
        assert sg[name] == pytest.approx(fd[0], rel=1e-7), name
        assert st[name] == pytest.approx(fd[1], rel=5e-5), name


@pytest.mark.parametrize("flat", [{"eta_c": 0.0}, {"lam": 0.0}])
def test_a_flat_threshold_has_null_derivatives_not_infinite_ones(flat):
    """eta = 0 (tau_cr does not see A) or lambda = 0: tau_cr/tau_cr^s is flat after the
    reversal, the implicit-function theorem divides by a zero curvature, and the infinite or
    NaN derivatives ended the CLI in the JSON writer's ValueError (exit 70)."""
    import json
    import math
    import subprocess
    import sys

    c = jamctl.critical_shear(0.6, levels=(1.1,), sensitivities=True, **flat)
    sens = c.record["sensitivities"]
    for key, d in sens.items():
        if key != "notes":
            assert all(v is None or math.isfinite(v) for v in d.values()), (key, d)
    assert sens["notes"]["gamma_at_min"] == "d2(tau_cr/tau_cr^s)/dgamma2 is 0 there: no derivative"
    key, val = next(iter(flat.items()))
    r = subprocess.run([sys.executable, "-m", "jamctl", "critical", "--rg", "0.6", "--levels",
                        "1.1", "--json", "--sensitivities", "--set", f"{key}={val}"],
                       capture_output=True, text=True, timeout=300)  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)[0]["sensitivities"]["gamma_at_min"]["rg"] is None


def test_a_path_that_cannot_be_differentiated_is_a_solver_failure():
    """psi ~ 0 at r_g = 0.01: CasADi's graph of the path failed inside ('Evaluation failed'),
    a RuntimeError that reached the user as an internal error."""
    from jamctl.errors import SolverError

    with pytest.raises(SolverError, match="sensitivities at rg = 0.01, gamma = 0: the strain "
                       "path or its derivatives could not be computed"):  # fmt: skip
        jamctl.critical_shear(0.01, levels=(1.1,), sensitivities=True, psi_c=1e-300)
