"""Jamming decided by the stress (Eq. 7), issue 13: one answer for every beta, both pressure
readings, homogeneous and layered; no flag contradicts its own margin; no chattering."""

import numpy as np
import pytest

from jamctl.bench import baselines
from jamctl.bench import jamming as study
from jamctl.io.scene import load_scene
from jamctl.io.schedule import Schedule
from jamctl.jobs.simulate import simulate_scene
from jamctl.solvers import jamming
from jamctl.solvers.critical import Reversal

EPS = 1e-6  # the default jam_margin


def reversal_scene(rg, beta, coupling, level, t_end=3000.0, mu_1=45.2, extra=""):
    return f"""
description = "held reversal"
[parameters]
rg = {rg}
beta = {beta}
mu_1 = {mu_1}
normal_stress_coupling = {"true" if coupling else "false"}
{extra}
[loading]
levels = [{level!r}]
reversal_times = [0.0]
t_end = {t_end}
"""


def run(write_scene, text, overrides=()):
    return simulate_scene(load_scene(write_scene(text), list(overrides)), quiet=True)[1]


def margin_in_strain_space(rg, coupling, level, gamma):
    """|tau_b|/tau_cr - 1 at strain gamma after the reversal, Eq. 7 in NumPy on the state
    of the strain ODE (not the simulator's)."""
    R = Reversal(rg, 0.38, coupling)
    eta = baselines.shape_functions(rg)[2]
    return level * R.tau_s / baselines.critical_shear(R.state(gamma), 1.0, eta, 0.38, coupling) - 1


TAU_MAX = {}


def tau_cr_max(rg, coupling):
    if (rg, coupling) not in TAU_MAX:
        TAU_MAX[rg, coupling] = Reversal(rg, 0.38, coupling).extrema(minimum=False)
    return TAU_MAX[rg, coupling]["tau_cr_max_ratio"]


@pytest.mark.parametrize("coupling", [True, False])
@pytest.mark.parametrize("rg", [0.6, -0.5, 0.05])
@pytest.mark.parametrize("beta", [0.25, 0.5, 1.0, 1.5, 2.0])
def test_jammed_exactly_below_tau_cr_max(write_scene, beta, rg, coupling):
    """beta x shapes x levels 1e-4 below / above tau_cr^max x both pressure readings."""
    tmax = tau_cr_max(rg, coupling)
    for side in (-1, 1):
        level = tmax * (1 + side * 1e-4)
        s = run(write_scene, reversal_scene(rg, beta, coupling, level))[0][4]
        h = s["held"]
        assert s["jammed"] == (side < 0) == h["jams"], (side, s["jam_note"])
        assert not (s["jammed"] and s["gamma_cr"] is None)
        if not s["jammed"]:
            assert s["t_jam"] is None and s["gamma_cr"] is None and s["min_margin"] > 0
            continue
        assert s["gamma_cr"] == h["gamma_cr"] and h["gamma_at_margin"] <= s["gamma_cr"]
        # the strain-space margin at gamma_at_margin is the tolerance (independent Eq. 7)
        if h["gamma_at_margin"] > 0:
            m = margin_in_strain_space(rg, coupling, level, h["gamma_at_margin"])
            assert m == pytest.approx(EPS, rel=1e-4, abs=1e-11)
        if s["t_jam"] is None:  # asymptotic: the tolerance lies beyond the hold
            assert beta <= 1 and h["t_at_margin"] > h["until"]
            assert s["min_margin"] > EPS
        else:  # reached in the run: IDAS agrees with the strain quadrature; gamma_jam is
            # ill-conditioned near the tangent (d margin/d gamma ~ 5e-3 there), so it is checked
            # through the margin it implies: the tolerance, to a few reltol (1e-8)
            if s["gamma_jam"] > 0:
                m = margin_in_strain_space(rg, coupling, level, s["gamma_jam"])
                assert abs(m - EPS) < 5e-8, m
            assert s["t_jam"] == pytest.approx(h["t_at_margin"], rel=1e-4, abs=1e-9)
            assert s["gamma_jam"] <= s["gamma_cr"]


def test_issue_example_beta_half_above_tau_cr_max_never_jams(write_scene):
    """beta = 0.5, r_g = -0.791, level 1.2499 > tau_cr^max (1.2424), mu_1 = 1, p = sigma_n: the
    rate dips to ~6e-4 of steady and recovers; the rate criterion used to call it jammed."""
    text = reversal_scene(-0.791, 0.5, False, 1.2499, t_end=20000.0, mu_1=1.0)
    assert tau_cr_max(-0.791, False) == pytest.approx(1.2424, abs=1e-4)
    s = run(write_scene, text, [("output_dt", 50.0)])[0][4]
    assert not s["jammed"] and s["gamma_cr"] is None and s["t_jam"] is None
    assert s["min_shear_rate"] / s["steady_shear_rate"] == pytest.approx(5.9e-4, rel=0.05)
    assert s["t_recover"] is not None  # back to the steady rate (by t_hat ~ 11550)
    assert s["final_shear_rate"] == pytest.approx(s["steady_shear_rate"], rel=1e-6)
    old = run(write_scene, text, [("output_dt", 50.0), ("jam_criterion", "rate")])[0][4]
    assert old["jammed"]  # the former default: a rate threshold, not Eq. 7


def test_fig4_at_beta_quarter_jams(write_scene):
    """Fig. 4 levels at beta = 0.25 (both below tau_cr^max): jammed, asymptotically."""
    for level in (1.1, 1.13):
        s = run(write_scene, reversal_scene(0.6, 0.25, True, level, t_end=900.0))[0][4]
        assert s["jammed"] and s["gamma_cr"] is not None
        assert s["t_jam"] is None and "asymptotic, algebraic" in s["jam_note"]


@pytest.mark.parametrize("coupling", [True, False])
@pytest.mark.parametrize("beta", [0.5, 1.0, 2.0])
def test_layered_uniform_agrees_with_homogeneous(write_scene, beta, coupling):
    """On uniform data the layered model (4 cells) gives the same jammed / t_jam as one cell,
    below and above tau_cr^max (mu_1 with inertia number 1e-3 at a margin of 0.1)."""
    tmax = tau_cr_max(0.6, coupling)
    for level in (tmax * (1 - 1e-3), tmax * (1 + 1e-4), 1.1):
        text = reversal_scene(0.6, beta, coupling, level, 400.0, study.mu_1_for(beta))
        over = [("cells", 4), ("output_dt", 4.0)]
        hom = run(write_scene, text, over)[0][4]
        lay = run(write_scene, text + '[solver]\nmodel = "layered"\n', over)[0][4]
        assert lay["jammed"] == hom["jammed"] and lay["gamma_cr"] == hom["gamma_cr"]
        if hom["t_jam"] is None:
            assert lay["t_jam"] is None
        else:
            assert lay["t_jam"] == pytest.approx(hom["t_jam"], rel=1e-5)
            assert lay["max_jammed_fraction"] == 1.0


@pytest.mark.parametrize("beta", [0.5, 1.0, 2.0])
def test_band_flags_never_contradict_their_margins(beta):
    """Band scene: part of the layer jams at 1.23 (above the bulk's tau_cr^max), then a ramp
    unjams it; every recorded flag agrees with its own cell's margin (NumPy Eq. 7)."""
    path = study._problems() / "layered_disordered_band.toml"
    sc = load_scene(path, [("cells", 16), ("beta", beta), ("mu_1", study.mu_1_for(beta))])
    t1 = {0.5: 1500.0, 1.0: 1500.0, 2.0: 400.0}[beta]
    pts = ((0.0, 1.23), (t1, 1.23), (t1 + 200, 1.4), (t1 + 300, 1.4))
    sc.cases[0].schedule = Schedule(pre=-1.23, points=pts)
    _, runs = simulate_scene(sc, quiet=True)
    _, setup, tr, _d, s = runs[0]
    assert study.flag_contradictions(setup, tr) == 0
    jams = [e for e in tr.events if e[1] == "jam"]
    if beta >= 1:  # the middle of the band jams, the bulk flows; the ramp frees it again
        assert jams and 0 < s["max_jammed_fraction"] < 1
        assert np.asarray(tr.flow)[-1].all()
        assert any(e[1] == "unjam" and e[0] > t1 for e in tr.events)
    else:  # beta = 0.5: the approach is algebraic, no cell reaches the tolerance by t1
        assert not jams and s["min_margin"] > EPS


@pytest.mark.parametrize("coupling", [True, False])
def test_no_chattering_at_the_jam_traction(write_scene, coupling):
    """Jammed at 1.1, unloaded and reloaded to exactly 1.1: stays jammed; a load 2e-3 above
    it beats tau_cr of the frozen state by more than the margin: unjams once and flows on."""
    text = f"""
description = "reload"
[parameters]
normal_stress_coupling = {"true" if coupling else "false"}
[[cases]]
label = "back"
pre = -1.1
schedule = [[0, 1.1], [1000, 1.1], [1050, 1.0], [1100, 1.1], [1200, 1.1]]
[[cases]]
label = "above"
pre = -1.1
schedule = [[0, 1.1], [1000, 1.1], [1050, 1.0], [1100, 1.102], [1200, 1.102]]
"""
    back, above = (r[4] for r in run(write_scene, text))
    assert [e["kind"] for e in back["events"]] == ["jam"] and back["t_jam"] < 1000
    assert back["final_shear_rate"] == 0.0
    assert [e["kind"] for e in above["events"]] == ["jam", "unjam"]
    assert 1050 < above["events"][1]["t_hat"] < 1100 and above["final_shear_rate"] > 0


def test_time_to_margin_scales_as_predicted():
    """t_jam(eps): ~eps^(1 - 1/beta) for beta < 1, ~ln(1/eps) for beta = 1, bounded for
    beta > 1 (strain-space quadrature, module jamctl.solvers.jamming)."""
    a0 = study.strain.steady_state(0.6, -1.0)
    tau_s = study.strain.critical_shear(a0, -1.0, 0.6, 0.38, True)

    def t(beta, eps):
        mu_1 = study.mu_1_for(beta)
        h = jamming.held_reversal(a0, 1.0, 1.1, np.inf, tau_s, eps, 0.6, 0.38, mu_1, beta, 10.0, 1)
        return h.t_at_margin

    e = np.array([1e-6, 1e-7, 1e-8])
    for beta in (0.5, 0.75):  # successive increments grow by 10^(1/beta - 1) per decade
        d = np.diff([t(beta, x) for x in e])
        assert d[1] / d[0] == pytest.approx(10 ** (1 / beta - 1), rel=1e-3)
    ts = np.array([t(1.0, x) for x in e])
    assert np.diff(ts)[1] == pytest.approx(np.diff(ts)[0], rel=1e-3)  # equal steps per decade
    ts = np.array([t(2.0, x) for x in e])
    assert 0 < ts[2] - ts[1] < 0.5 * (ts[1] - ts[0])  # converging: finite-time stop


def test_jam_margin_below_the_solver_resolution_is_refused(write_scene):
    from jamctl.errors import InputError

    text = reversal_scene(0.6, 1.0, True, 1.1)
    with pytest.raises(InputError, match=r"solver.jam_margin: 1e-09 .*>= 10 x solver.reltol"):
        load_scene(write_scene(text), [("jam_margin", 1e-9)])
    load_scene(write_scene(text), [("jam_margin", 1e-9), ("reltol", 1e-10)])
