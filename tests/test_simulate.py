"""Time DAE (IDAS): invariants, jamming/unjamming, Figs. 4-5 behaviour, model reductions."""

import numpy as np
import pytest
from conftest import PROBLEMS, run_bundled
from scipy.integrate import solve_ivp

from jamctl.bench import baselines
from jamctl.discretise import layer as dae
from jamctl.discretise.reduction import Choice, build_setup
from jamctl.io.scene import load_scene
from jamctl.io.schedule import Schedule
from jamctl.jobs.simulate import simulate_scene
from jamctl.model import equations as model
from jamctl.model import strain
from jamctl.solvers import jamming
from jamctl.solvers.critical import Reversal
from jamctl.solvers.simulate import Simulator


def _orientations(setup, tr):
    n = model.state_size(setup.reduction)
    X = np.asarray(tr.x)
    return X[:, :-1].reshape(len(X), setup.cells, n)


def _matrices(a, reduction):
    return np.array([np.array(model.to_matrix(v, reduction)) for v in a])


@pytest.mark.parametrize("orientation", ["planar", "full"])
def test_invariants_along_fig4_paths(orientation):
    """tr A = 1, A symmetric positive semi-definite along every simulated path."""
    _, runs = run_bundled("fig4_double_reversal", (("orientation", orientation),))
    for _case, setup, tr, d, _summ in runs:
        assert setup.reduction == orientation
        A = _matrices(_orientations(setup, tr)[:, 0, :], orientation)
        assert np.max(np.abs(np.trace(A, axis1=1, axis2=2) - 1)) < 1e-9
        assert np.max(np.abs(A - A.transpose(0, 2, 1))) == 0.0
        assert np.min(np.linalg.eigvalsh(A)) > -1e-12
        assert np.all(np.isfinite(d["shear_rate"]))


def test_fig4_behaviour():
    """Both cases jam below and close to gamma_cr, unjam at the second reversal, recover."""
    _, runs = run_bundled("fig4_double_reversal")
    summ = {r[0].label: r[4] for r in runs}
    for lab in ("1.1", "1.13"):
        s = summ[lab]
        assert s["jammed"] and s["t_unjam"] == 900.0
        assert s["gamma_jam"] < s["gamma_cr"]
        assert s["gamma_cr"] - s["gamma_jam"] < 0.01 * s["gamma_cr"]
        assert s["t_recover"] is not None
        assert s["final_shear_rate"] == pytest.approx(
            s["steady_shear_rate"], rel=0.01
        )  # back to the steady rate of the same |tau_b|
    assert summ["1.13"]["gamma_jam"] > summ["1.1"]["gamma_jam"]
    for lab in ("1.1", "1.13"):  # IDAS against the strain-space decision of the same hold
        s, h = summ[lab], summ[lab]["held"]
        assert h["jams"] and h["gamma_cr"] == s["gamma_cr"]
        assert s["gamma_jam"] == pytest.approx(h["gamma_at_margin"], rel=1e-6)
        assert s["t_jam"] == pytest.approx(h["t_at_margin"], rel=1e-5)
    # frozen while jammed: no creeping strain between t_jam and the second reversal
    case, setup, tr, d, _ = runs[0]
    t = d["t"]
    k = (t > summ["1.1"]["t_jam"]) & (t < 900)
    assert np.ptp(d["gamma"][k]) == 0.0 and np.all(d["shear_rate"][k] == 0.0)


def test_fig5_behaviour_matches_the_strain_space_threshold():
    """A case jams iff its level is below tau_cr^max/tau_cr^s (strain space, independent)."""
    _, runs = run_bundled("fig5_no_jam")
    R = Reversal(0.6, 0.38, True)
    tmax = R.critical()["tau_cr_max_ratio"]
    rec = {}
    for _case, _setup, _tr, _d, s in runs:
        assert s["jammed"] == (s["tau_b_ratio"] < tmax), (s["tau_b_ratio"], tmax)
        if not s["jammed"]:
            assert 0 < s["min_shear_rate"] < s["steady_shear_rate"]  # hardening slows it
            rec[s["tau_b_ratio"]] = s["t_recover"]
    assert rec[1.3] < rec[1.25]  # the larger traction recovers faster


def test_time_path_follows_the_strain_ode_and_jam_time_matches_quadrature():
    """IDAS time path vs an independent SciPy integration in strain of [A, t](gamma)."""
    _, runs = run_bundled("fig4_double_reversal")
    case, setup, tr, d, summ = runs[0]
    A = _orientations(setup, tr)[:, 0, :]
    t, gam = d["t"], d["gamma"]
    fn = strain.strain_functions("planar")
    q = strain._q(0.6, setup.mu_s, True)
    tau = 1.1 * setup.tau_scale

    def omega(a):
        return dae.closed_form_cell(
            a, tau, 1.0, 0.6, setup.mu_s, setup.mu_1, setup.beta, setup.H_over_d, True, "planar"
        )[2]

    def rhs(_, y):
        return np.r_[np.array(fn.rate(y[:3], 1.0, q)).ravel(), 1.0 / omega(y[:3])]

    eps = setup.jam_margin  # the stress margin reaches the tolerance
    ev = lambda g, y: tau / float(fn.tau_cr(y[:3], 1.0, q)) - 1 - eps
    ev.terminal = True
    sol = solve_ivp(
        rhs,
        (0, 5),
        np.r_[setup.a0[0], 0.0],
        method="DOP853",
        rtol=1e-11,
        atol=1e-13,
        events=ev,
        dense_output=True,
    )
    g_star, t_star = sol.t_events[0][0], sol.y_events[0][0][3]
    assert summ["gamma_jam"] == pytest.approx(g_star, rel=1e-6)
    assert summ["t_jam"] == pytest.approx(t_star, rel=1e-4)
    k = (t > 0) & (t < summ["t_jam"])
    for j in np.nonzero(k)[0][::20]:
        np.testing.assert_allclose(A[j], sol.sol(gam[j])[:3], atol=1e-6)
        assert t[j] == pytest.approx(sol.sol(gam[j])[3], rel=1e-4, abs=1e-3)


def test_layered_with_uniform_data_reproduces_homogeneous():
    """The richer model reproduces the leaner one where both apply (to solver tolerance)."""
    scene = load_scene(PROBLEMS / "fig4_double_reversal.toml", [("cells", 6), ("output_dt", 20.0)])
    scene.cases = scene.cases[:1]
    _, hom = simulate_scene(scene, quiet=True)
    _, lay = simulate_scene(scene, force_model="layered", quiet=True)
    dh, dl = hom[0][3], lay[0][3]
    assert lay[0][1].cells == 6
    # the jam time is ill-conditioned (rate ~ 1e-3 of steady there): ~1e-8 state -> ~1e-5 time
    np.testing.assert_allclose(dl["t"], dh["t"], rtol=1e-5)
    np.testing.assert_allclose(dl["shear_rate"], dh["shear_rate"], rtol=1e-5, atol=1e-8)
    np.testing.assert_allclose(dl["gamma"], dh["gamma"], rtol=1e-5, atol=1e-7)
    assert lay[0][4]["t_jam"] == pytest.approx(hom[0][4]["t_jam"], rel=1e-5)


def test_full_orientation_reproduces_planar_and_handles_out_of_plane():
    _, planar = run_bundled("fig4_double_reversal")
    _, full = run_bundled("fig4_double_reversal", (("orientation", "full"),))
    for p, f in zip(planar, full):
        assert f[4]["t_jam"] == pytest.approx(p[4]["t_jam"], rel=5e-5)  # ill-conditioned
        np.testing.assert_allclose(f[3]["gamma"], p[3]["gamma"], rtol=1e-5, atol=1e-6)


def test_out_of_plane_start_selects_full_model(write_scene, tmp_path):
    c, s = np.cos(0.4), np.sin(0.4)
    n = np.array([c, 0.0, s])  # grains tilted out of the shear plane
    A = 0.7 * np.outer(n, n) + 0.3 * np.eye(3) / 3
    p = write_scene(f"""
description = "tilted start"
[initial]
state = "tensor"
A = {A.tolist()}
[loading]
levels = [1.4]
reversal_times = [0.0]
t_end = 300.0
""")
    choice, runs = simulate_scene(load_scene(p), quiet=True)
    assert (choice.model, choice.orientation) == ("homogeneous", "full")
    setup, tr = runs[0][1], runs[0][2]
    Am = _matrices(_orientations(setup, tr)[:, 0, :], "full")
    assert np.max(np.abs(np.trace(Am, axis1=1, axis2=2) - 1)) < 1e-9
    assert np.min(np.linalg.eigvalsh(Am)) > -1e-12
    assert abs(Am[-1, 0, 2]) < abs(Am[0, 0, 2])  # shear rotates grains into the plane


def test_ramp_unjams_a_jammed_layer_when_traction_allows(write_scene):
    """A jammed layer under a rising traction flows again at the threshold, not before."""
    p = write_scene("""
description = "ramp"
[[cases]]
label = "ramp"
pre = -1.1
schedule = [[0, 1.1], [800, 1.1], [1200, 1.5], [1400, 1.5]]
""")
    _, runs = simulate_scene(load_scene(p), quiet=True)
    s = runs[0][4]
    assert s["jammed"] and s["t_jam"] < 800 < s["t_unjam"] < 1200
    kinds = [e["kind"] for e in s["events"]]
    assert kinds == ["jam", "unjam"]
    # it flows again exactly where the traction beats tau_cr of the frozen state by the margin
    A = np.array(s["A_at_jam"])
    a = model.vectors(A[None], "planar")[0]
    tcr = baselines.critical_shear(a, 1.0, baselines.shape_functions(0.6)[2], 0.38, True)
    tau_s = runs[0][1].tau_scale
    lv = tcr * (1 + 1e-6 * (1 + jamming.UNJAM_SLACK)) / tau_s
    assert s["t_unjam"] == pytest.approx(800 + 400 * (lv - 1.1) / 0.4, rel=1e-9)


def test_ramp_unjams_each_cell_at_its_closed_form_threshold():
    """On a ramp, every jammed cell of a layer flows again exactly when the ramp's traction
    beats tau_cr of its frozen orientation by the margin (cell by cell, Eq. 7 in NumPy)."""
    scene = load_scene(
        PROBLEMS / "layered_disordered_band.toml", [("cells", 12), ("output_dt", 5.0)]
    )
    setup = build_setup(scene, Choice("layered", "planar", "test"), -1.1)
    ramp = (1000.0, 1400.0, 1.1, 1.5)
    sch = Schedule(
        pre=-1.1, points=((0.0, 1.1), (ramp[0], ramp[2]), (ramp[1], ramp[3]), (1500.0, 1.5))
    )
    tr = Simulator(setup).run(sch)
    X = np.asarray(tr.x)
    unjams = [(t, cells) for t, kind, cells in tr.events if kind == "unjam" and t > ramp[0]]
    assert unjams, tr.events
    eps = setup.jam_margin * (1 + jamming.UNJAM_SLACK)
    checked = 0
    for t_event, cells in unjams:
        k = tr.t.index(t_event)
        for i in cells:
            a = X[k, 3 * i : 3 * i + 3]
            eta = baselines.shape_functions(setup.rg[i])[2]
            tcr = baselines.critical_shear(a, 1.0, eta, setup.mu_s, setup.coupling)
            lv = (1 + eps) * tcr / setup.tau_scale
            t_expect = ramp[0] + (ramp[1] - ramp[0]) * (lv - ramp[2]) / (ramp[3] - ramp[2])
            if ramp[0] < t_expect < ramp[1]:
                assert abs(t_event - t_expect) < 1e-8 * t_expect, (i, t_event, t_expect)
                checked += 1
    assert checked >= 2, (checked, unjams)


def test_immediate_jam_below_the_post_reversal_threshold():
    """Below tau_cr(0+) (the pressure jump, coupling on) the layer jams at the reversal."""
    scene = load_scene(PROBLEMS / "fig4_double_reversal.toml")
    scene.cases[0].schedule = Schedule.reversals(1.02, [0.0, 100.0], 200.0)
    choice = Choice("homogeneous", "planar", "test")
    setup = build_setup(scene, choice, -1.02)
    tr = Simulator(setup).run(scene.cases[0].schedule)
    assert tr.events[0][:2] == (0.0, "jam") and tr.events[1][:2] == (100.0, "unjam")


def test_illinois_root_finder():
    """The event locator's root finder: a closed-form root, and a sentinel jump (IDAS failing
    past the jamming point returns -1) that must still be bracketed to the true crossing."""
    import math

    from jamctl.solvers.roots import illinois

    r = illinois(lambda t: math.cos(t), 0.0, 3.0, xtol=1e-14)
    assert abs(r - math.pi / 2) < 2e-14 and math.cos(r) <= 0
    jump = lambda t: 1.0 - t / 0.7 if t < 0.9 else -1.0  # root 0.7, sentinel past 0.9
    assert abs(illinois(jump, 0.0, 5.0, xtol=1e-13) - 0.7) < 1e-12
    with pytest.raises(Exception, match="not bracketed"):
        illinois(lambda t: 1.0, 0.0, 1.0, xtol=1e-12)


def test_gamma_cr_is_for_the_traction_at_the_jam(write_scene):
    """A varying schedule reports no gamma_cr of its first level beside a gamma_jam of another:
    null with the reason; a constant traction reports gamma_cr of that traction."""
    import jamctl

    path = write_scene(
        'description = "ramp down into a jam"\n'
        '[[cases]]\nlabel = "ramp"\npre = -1.3\n'
        "schedule = [[0.0, 1.3], [50.0, 1.1], [800.0, 1.1]]\n"
        '[[cases]]\nlabel = "constant"\npre = -1.1\nschedule = [[0.0, 1.1], [800.0, 1.1]]\n'
    )
    res = jamctl.simulate(jamctl.load_scene(path, accuracy="fast"))
    ramp, const = res["ramp"], res["constant"]
    assert ramp.jammed and ramp.gamma_cr is None and ramp.summary["held"] is None
    assert "is a ramp" in ramp.summary["gamma_cr_note"]
    assert const.jammed and const.gamma_cr is not None
    assert 0 < const.gamma_jam <= const.gamma_cr < const.gamma_jam * 1.01
    crit = jamctl.critical_shear(0.6, (1.1,))
    assert abs(const.gamma_cr - crit.gamma_cr[1.1]) < 1e-7
