"""Numerical stability at the extremes (issue 6): every case finishes, keeps tr A = 1 and A
positive semi-definite, has no NaN or inf, and agrees with the reference where one exists; a case
the method cannot handle fails loudly with a clear message. The larger matrix is marked slow."""

import numpy as np
import pytest

from jamctl.io.scene import load_scene
from jamctl.jobs.simulate import simulate_scene
from jamctl.model import equations as model
from jamctl.model import strain
from jamctl.model.strain import SolverError
from jamctl.solvers.critical import Reversal


def scene_text(rg=0.6, levels="[1.3]", times="[0.0]", t_end=300.0, extra=""):
    return f"""
description = "extreme case"
[parameters]
rg = {rg}
{extra}
[loading]
levels = {levels}
reversal_times = {times}
t_end = {t_end}
"""


def check_path(choice, runs):
    for _case, setup, tr, d, _summ in runs:
        n = model.state_size(setup.reduction)
        X = np.asarray(tr.x)
        assert np.all(np.isfinite(X)) and np.all(np.isfinite(d["shear_rate"]))
        A = np.array(
            [np.array(model.to_matrix(v, setup.reduction)) for v in X[:, :-1].reshape(-1, n)]
        )
        assert np.max(np.abs(np.trace(A, axis1=1, axis2=2) - 1)) < 1e-9
        assert np.min(np.linalg.eigvalsh(A)) > -1e-9
    return runs


def simulate(write_scene, text, overrides=()):
    return check_path(*simulate_scene(load_scene(write_scene(text), list(overrides)), quiet=True))


RGS = [-0.99, -0.5, -1e-6, 0.0, 1e-6, 0.5, 0.99]


@pytest.mark.parametrize("rg", RGS)
def test_shapes_strain_space_and_time(write_scene, rg):
    c = Reversal(rg).critical((1.1,))
    assert all(np.isfinite(v) for v in (c["tau_cr_max_ratio"], c["gamma_at_max"]))
    runs = simulate(write_scene, scene_text(rg=rg, t_end=200.0))
    s = runs[0][4]
    assert s["jammed"] == (1.3 < c["tau_cr_max_ratio"])


@pytest.mark.parametrize("side", [-1, 1])
def test_traction_just_below_and_above_threshold(write_scene, side):
    R = Reversal(0.6)
    ex = R.extrema(minimum=False)
    level = ex["tau_cr_max_ratio"] * (1 + side * 1e-8)
    g = Reversal(0.6).gamma_cr(level)
    if side < 0:
        assert g is not None and g < ex["gamma_at_max"]
    else:
        assert g is None
    runs = simulate(
        write_scene, scene_text(levels=f"[{level!r}]", t_end=30000.0), [("output_dt", 10.0)]
    )
    s = runs[0][4]
    # 1e-8 on either side of tau_cr^max (the margin's minimum is within 1e-8 of 0, far below
    # the 1e-6 tolerance): strain space decides, and says what Eq. 7 says
    assert s["jammed"] == (side < 0) and (s["gamma_cr"] is None) == (side > 0)
    if s["t_jam"] is not None:
        assert s["gamma_jam"] <= s["gamma_cr"] <= ex["gamma_at_max"]
    else:  # held to t_end, then the margin has not reached the tolerance yet
        assert side > 0 or s["held"]["t_at_margin"] > 30000.0


def test_very_large_traction_fails_loudly_with_coupling(write_scene):
    with pytest.raises(SolverError, match="no positive pressure"):
        simulate(write_scene, scene_text(levels="[1000.0]", t_end=50.0))


def test_very_large_traction_without_coupling(write_scene):
    runs = simulate(
        write_scene, scene_text(levels="[1000.0]", t_end=20.0), [("normal_stress_coupling", False)]
    )
    assert not runs[0][4]["jammed"] and runs[0][4]["final_shear_rate"] > 1


@pytest.mark.parametrize("criterion", ["margin", "rate"])
@pytest.mark.parametrize("beta", [0.25, 0.5, 1.0, 2.0])
def test_beta_range_jams_and_unjams(write_scene, beta, criterion):
    # mu_1 chosen so that the steady inertia number is ~1e-3 for every beta (the default mu_1 is
    # calibrated for beta = 1); for beta < 1 the approach to jamming is algebraic (slow):
    # beta = 0.25 gives gamma_dot ~ t^(-4/3). The stress criterion then says "jams" (strain
    # space) long before the margin reaches its tolerance; the optional rate criterion stops it
    # when it is practically stopped (a looser fraction at beta = 0.25)
    t1 = 5000.0
    mu_1 = 0.038 / 1e-3**beta
    runs = simulate(
        write_scene,
        scene_text(
            levels="[1.1]",
            times=f"[0.0, {t1}]",
            t_end=t1 + 200,
            extra=f"beta = {beta}\nmu_1 = {mu_1}",
        ),
        [
            ("output_dt", 20.0 if beta < 0.5 else 5.0),
            ("jam_criterion", criterion),
            ("jam_rate_fraction", 1e-2 if beta < 0.5 else 1e-3),
        ],
    )
    s = runs[0][4]
    assert s["jammed"]
    if criterion == "rate":
        assert s["t_unjam"] == t1 and s["gamma_jam"] < Reversal(0.6).gamma_cr(1.1)
        return
    h = s["held"]
    assert h["jams"] and h["gamma_at_margin"] < s["gamma_cr"]
    if beta < 1:  # asymptotic: the tolerance is reached only long after the hold ends
        assert s["t_jam"] is None and h["t_at_margin"] > 100 * t1
        assert "after the hold ends" in s["jam_note"]
    else:
        assert s["t_unjam"] == t1 and s["t_jam"] == pytest.approx(h["t_at_margin"], rel=1e-4)
        assert s["gamma_jam"] == pytest.approx(h["gamma_at_margin"], rel=1e-6)


def test_large_strain_in_strain_space():
    a = strain.integrate(strain.steady_state(0.6, -1.0), 1.0, 1e4, 0.6)
    np.testing.assert_allclose(a, strain.steady_state(0.6, 1.0), atol=1e-9)


def test_tight_tolerances(write_scene):
    runs = simulate(
        write_scene, scene_text(levels="[1.1]", t_end=800.0), [("reltol", 1e-12), ("abstol", 1e-14)]
    )
    ref = Reversal(0.6).gamma_cr(1.1)
    assert runs[0][4]["gamma_jam"] < ref
    c = Reversal(0.6, tol=1e-14).critical((1.1,))
    assert c["gamma_cr"][1.1] == pytest.approx(ref, rel=1e-10)


def test_perfectly_aligned_start(write_scene):
    text = (
        scene_text(t_end=200.0) + '[initial]\nstate = "tensor"\nA = [[1.0, 0.0, 0.0], '
        "[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]\n"
    )
    runs = simulate(write_scene, text)
    assert runs[0][0] is not None


def test_long_jammed_interval_and_zero_traction(write_scene):
    text = """
description = "jam, hold long, zero traction, back"
[[cases]]
label = "hold"
pre = -1.1
schedule = [[0, 1.1], [100000, 1.1], [100000, 0.0], [100100, 0.0], [100100, -1.3], [100600, -1.3]]
"""
    runs = simulate(write_scene, text)
    s = runs[0][4]
    kinds = [e["kind"] for e in s["events"]]
    assert kinds == ["jam", "unjam"] and s["events"][1]["t_hat"] == 100100.0
    d = runs[0][3]
    k = (d["t"] > s["t_jam"]) & (d["t"] < 100100.0)
    assert np.ptp(d["gamma"][k]) == 0.0 and np.all(d["shear_rate"][k] == 0)


def test_many_cells(write_scene):
    text = scene_text(t_end=50.0) + "[initial]\nband_width = 0.2\nband_disorder = 0.3\n"
    simulate(write_scene, text, [("cells", 256), ("output_dt", 25.0)])


@pytest.mark.slow
@pytest.mark.parametrize("rg", RGS)
@pytest.mark.parametrize("level", [1.05, 1.2, 2.0])
@pytest.mark.parametrize("coupling", [True, False])
def test_matrix_slow(write_scene, rg, level, coupling):
    simulate(
        write_scene,
        scene_text(rg=rg, levels=f"[{level}]", times="[0.0, 1000.0]", t_end=2000.0),
        [("normal_stress_coupling", coupling)],
    )


@pytest.mark.slow
def test_cells_1024_slow(write_scene):
    text = scene_text(t_end=100.0) + "[initial]\nband_width = 0.2\nband_disorder = 0.3\n"
    simulate(write_scene, text, [("cells", 1024), ("output_dt", 50.0)])


@pytest.mark.slow
def test_strain_1e4_in_time_slow(write_scene):
    runs = simulate(write_scene, scene_text(levels="[1.3]", t_end=4.0e5), [("output_dt", 200.0)])
    assert runs[0][3]["gamma"][-1] > 1e4


def test_near_isotropic_shapes_report_no_strain_they_cannot_resolve():
    """The curve deviates from 1 by about r_g^2: at |r_g| = 1e-6 the minimum's strain is its
    limit (2.4371, as at 1e-4 to 1e-3), below 1e-10 it is not determined in double precision
    and is reported as null (it was 1.60 at 1e-12 and 5.14 at 1e-14), the ratios 1. Without
    the coupling the deviation goes as r_g^3 and the strains are null below 1e-6 (between
    3e-10 and 1e-9 the search ran out of strain: 'no bracket')."""
    import jamctl
    from jamctl.solvers.critical import FLAT_RG

    ref = jamctl.critical_shear(1e-4, levels=1.1).gamma_at_min
    near = jamctl.critical_shear(1e-6, levels=1.1)
    assert near.gamma_at_min == pytest.approx(ref, abs=2e-3) and near.gamma_at_max == 0.0
    loose = jamctl.critical_shear(1.1e-6, levels=1.1, normal_stress_coupling=False)
    assert loose.gamma_at_max == pytest.approx(
        jamctl.critical_shear(1e-4, levels=1.1, normal_stress_coupling=False).gamma_at_max,
        abs=1e-3,
    )
    for rg in (FLAT_RG[True] / 2, 1e-12, -1e-13, 1.4e-10, -3e-10, FLAT_RG[False] / 2):
        # without coupling the round-off slopes never changed sign: the bracket search ran
        # to its strain limit ("no bracket", exit 3)
        for coupling in (True, False) if abs(rg) < FLAT_RG[True] else (False,):
            c = jamctl.critical_shear(rg, levels=(1.1, 0.9), normal_stress_coupling=coupling)
            assert c.gamma_at_max is None and c.gamma_at_min is None
            assert c.tau_cr_max_ratio == pytest.approx(1.0, abs=1e-12)
            assert c.tau_cr_min_ratio == pytest.approx(1.0, abs=1e-12)
            assert c.record["gamma_at_min"] is None
            assert c.gamma_cr == {1.1: None, 0.9: 0.0}


def test_a_strain_path_too_long_to_integrate_is_a_solver_failure(tmp_path):
    """A goal strain of 1e6 (CVODES runs out of steps; 1e5 integrates): a one-line solver
    failure, exit 3, from the protocol and control commands alike (it was an internal error,
    exit 70, with CasADi's message)."""
    import subprocess
    import sys

    assert np.all(np.isfinite(Reversal(0.6, 0.38, True).state(1e5)))
    with pytest.raises(SolverError, match=r"could not integrate to gamma = 1e\+06"):
        Reversal(0.6, 0.38, True).state(1e6)
    for cmd, scene in (("protocol", "protocol_least_work"), ("control", "control_mismatch")):
        out = tmp_path / cmd
        r = subprocess.run(
            [sys.executable, "-m", "jamctl", cmd, scene, "--out", str(out), "--set",
             f"{cmd}.goal_strain=1e6"], capture_output=True, text=True,
        )  # fmt: skip
        err = r.stderr.strip().splitlines()
        assert r.returncode == 3 and len(err) == 1 and "CV_TOO_MUCH_WORK" in err[0], r.stderr
        assert not out.exists()
    # the time to the goal at a level bound of 1e6 (no positive pressure under the coupling)
    r = subprocess.run(
        [sys.executable, "-m", "jamctl", "protocol", "protocol_least_work", "--out",
         str(tmp_path / "lm"), "--set", "protocol.level_max=1e6"], capture_output=True, text=True,
    )  # fmt: skip
    err = r.stderr.strip().splitlines()
    assert r.returncode == 3 and len(err) == 1 and "level 1e+06" in err[0], r.stderr


def test_recovered_idas_failures_are_one_note_not_a_flood(tmp_path):
    """mu_1 = 1e-9: rates of order 1e9, IDAS fails on its first long steps and the simulator
    integrates those intervals again in shorter steps. The answer stands (the jam strain is the
    strain-space gamma_cr), summary.json counts the failures, and stderr carries one note per
    case instead of SUNDIALS' own lines ("At t = ..., the corrector convergence failed")."""
    import json
    import subprocess
    import sys

    out = tmp_path / "o"
    r = subprocess.run([sys.executable, "-m", "jamctl", "run", "fig4_double_reversal", "--out",
                        str(out), "--set", "mu_1=1e-9", "--accuracy", "fast"],
                       capture_output=True, text=True, timeout=300)  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert "corrector" not in r.stderr and "At t =" not in r.stderr
    notes = [ln for ln in r.stderr.splitlines() if ln.startswith("jamctl: note: case")]
    cases = json.loads((out / "summary.json").read_text())["cases"]
    assert len(notes) == len(cases) == 2
    for c, note in zip(cases, notes):
        rt = c["solver_retries"]
        assert rt["count"] >= 1 and "IDA_CONV_FAIL" in rt["why"] and f"{rt['count']} int" in note
        assert c["jammed"] and abs(c["gamma_jam"] - c["gamma_cr"]) <= 1e-4 * c["gamma_cr"]


def test_a_jam_time_quadrature_that_fails_is_one_clean_line(tmp_path):
    """beta = 0.01: the rate u^(1/beta) underflows near jamming and the strain-space
    quadrature of the time to the margin fails. One line, exit 3, in the words of the other
    solver failures (it carried CasADi's source path and a CasADi warning line before it)."""
    import subprocess
    import sys

    out = tmp_path / "o"
    r = subprocess.run(
        [sys.executable, "-m", "jamctl", "run", "fig4_double_reversal", "--accuracy", "fast",
         "--out", str(out), "--quiet", "--set", "beta=0.01"], capture_output=True, text=True,
    )  # fmt: skip
    err = r.stderr.strip().splitlines()
    assert r.returncode == 3 and len(err) == 1, r.stderr
    assert err[0].startswith("jamctl: solver failure: jamming: the time to the margin 1e-06")
    assert err[0].endswith('failed: CVode returned "CV_FIRST_RHSFUNC_ERR".')
    assert not out.exists()
