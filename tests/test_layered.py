"""Layered model on a non-uniform scene: grid convergence with the observed order."""

import numpy as np
from conftest import PROBLEMS

from jamctl.io.scene import load_scene
from jamctl.io.schedule import Schedule
from jamctl.jobs.simulate import simulate_scene


def _solve(cells):
    scene = load_scene(
        PROBLEMS / "layered_disordered_band.toml",
        [("cells", cells), ("output_dt", 50.0), ("reltol", 1e-10), ("abstol", 1e-12)],
    )
    scene.cases[0].schedule = Schedule.reversals(1.3, [0.0], 300.0)
    choice, runs = simulate_scene(scene, quiet=True)
    assert choice.model == "layered"
    d = runs[0][3]
    return np.array([d["gamma"][-1], d["shear_rate"][-1], d["A_p"][-1]])


def test_grid_convergence_is_second_order():
    Q = {n: _solve(n) for n in (16, 32, 64, 128)}
    e = [np.abs(Q[n] - Q[2 * n]) for n in (16, 32, 64)]
    order = np.log2(e[-2] / e[-1])  # from 32/64/128
    assert np.all(order > 1.6) and np.all(order < 2.5), order
    assert np.all(e[-1] < e[-2])


def test_band_is_visible_only_in_the_layered_model():
    """The disordered band hardens: its cells are slower than the bulk after the reversal."""
    scene = load_scene(
        PROBLEMS / "layered_disordered_band.toml", [("cells", 32), ("output_dt", 25.0)]
    )
    scene.cases[0].schedule = Schedule.reversals(1.3, [0.0], 200.0)
    _, runs = simulate_scene(scene, quiet=True)
    d = runs[0][3]
    rate = d["field_rate"][-1]
    mid, edge = rate[len(rate) // 2], rate[0]
    assert mid < edge
    assert np.ptp(d["field_A_p"][1]) > 0.01


def test_layered_idas_matches_the_independent_scipy_implementation():
    """jamctl (CasADi model, IDAS, sparse QR, p and u algebraic) against baselines.LayerODE (NumPy
    transcription, p and u eliminated, SciPy BDF): the same A field at t_hat = 200."""
    from jamctl.bench.workprecision import _layer_idas, _layer_scipy, _layer_setup

    setup = _layer_setup(24, 1e-10)  # > 8 cells: the QR linear solver
    _, a_jamctl = _layer_idas(setup)
    a_scipy = _layer_scipy(setup, "BDF", 1e-10)
    assert np.ptp(a_jamctl[:, 0]) > 1e-3  # a non-uniform field, not a trivial agreement
    assert np.max(np.abs(a_jamctl - a_scipy)) < 1e-8  # measured 4.8e-10


def test_vectorised_closed_form_equals_the_cellwise_one():
    """closed_form_cells over mixed cells (flowing, jammed, per-cell tractions) = one by one."""
    from jamctl.discretise import layer as dae

    rng = np.random.default_rng(3)
    a = np.column_stack(
        [rng.uniform(0.3, 0.5, 6), rng.uniform(0.3, 0.5, 6), rng.uniform(-0.2, 0.2, 6)]
    )
    rg = np.array([-0.6, -0.1, 0.0, 0.2, 0.6, 0.9])
    tau = np.array([0.0, 0.2, 0.3, 0.45, 0.6, 0.25])
    p, u, om = dae.closed_form_cells(a, tau, -1.0, rg, 0.38, 45.2, 1.0, 10.0, True, "planar")
    assert np.any(u == 0) and np.any(u > 0)
    for i in range(6):
        one = dae.closed_form_cell(a[i], tau[i], -1.0, rg[i], 0.38, 45.2, 1.0, 10.0, True, "planar")
        assert np.allclose(one, (p[i], u[i], om[i]), rtol=1e-14, atol=0)
    # against the scalar model formulas (Eq. 6 and sigma_yy = -sigma_n), independently
    from jamctl.model import equations as model

    i = int(np.argmax(u))
    lam, psi, eta = (float(v) for v in model.shape_functions(rg[i]))
    c, k = 1 - eta * (a[i, 0] + a[i, 1]), (2 / 3) * eta * -1.0 * a[i, 2]
    p_i = 1 - k * tau[i] / c
    assert abs(p[i] - p_i) < 1e-14 and abs(u[i] - (tau[i] / (c * p_i) - 0.38) / 45.2) < 1e-14
