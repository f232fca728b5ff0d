"""Closed-loop control: NMPC + MHE against the open-loop design, the estimator, the stepped
plant, generated code, seeds, bad input and the controller's fallback."""

import json
import math
import re
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import jamctl
from jamctl.buffers import call
from jamctl.io.scene import load_scene
from jamctl.io.schedule import Schedule
from jamctl.solvers.control import codegen, estimator, job, loop, setting
from jamctl.solvers.control.controller import NMPC
from jamctl.solvers.protocol.transcription import IPOPT_OPTIONS
from jamctl.solvers.simulate import Simulator

ROOT = Path(__file__).resolve().parents[1]

SMALL = """description = "small closed loop"
kind = "control"
[parameters]
rg = 0.6
[plant]
{plant}
[control]
goal_strain = 2.0
final_time = 200.0
sample = 20.0
horizon = {horizon}
[estimator]
{estimator}
"""


def small(write_scene, plant="rg = 0.55\nnoise = 0.01\nseed = 1", horizon=5,
          est='kind = "mhe"\nwindow = 4', name="scene.toml"):  # fmt: skip
    return write_scene(SMALL.format(plant=plant, horizon=horizon, estimator=est), name)


@pytest.fixture(scope="module")
def exact_loop(tmp_path_factory):
    """Plant = model, no noise, the true state, a horizon over the whole run."""
    path = tmp_path_factory.mktemp("exact") / "exact.toml"
    path.write_text(SMALL.format(plant="noise = 0.0\nreltol = 1e-11", horizon=10,
                                 estimator='kind = "none"'))  # fmt: skip
    st = setting.read(load_scene(path))
    return st, loop.run_closed_loop(st)


def test_closed_loop_with_the_true_state_reproduces_the_open_loop_design(exact_loop):
    """Principle of optimality: re-planned at every sample over the whole remaining time from
    the true state of a plant equal to the model, the moves are the open-loop optimum. IPOPT
    meets its tolerance (1e-8) on the objective's first-order conditions; where the work is
    flat in the levels they are then known to about its square root, 1e-4 (measured 1.1e-6).
    The work is the same to 1e-6 (measured 6e-8)."""
    st, res = exact_loop
    levels = np.array([r["level"] for r in res["steps"]])
    assert np.max(np.abs(levels - st.plan["levels"])) <= np.sqrt(IPOPT_OPTIONS["ipopt.tol"])
    s = res["summary"]
    assert abs(s["work"] - st.plan["value"]) <= 1e-6 * st.plan["value"]
    assert not s["jammed"] and s["goal_reached"] and s["fallbacks"] == 0
    # every plan solved (by the SQP, or by IPOPT where the SQP stalled: counted as a rescue)
    statuses = [r["controller"]["status"] for r in res["steps"][:-1]]
    assert all(x.endswith(": Solve_Succeeded") for x in statuses)
    assert s["rescues"] == sum("; ipopt: " in x for x in statuses)


def test_sqp_and_ipopt_give_the_same_moves(exact_loop):
    """The controller's two NLP solvers, an active-set SQP and an interior point, on the same
    closed loop: the same moves to the open-loop comparison's tolerance, sqrt(1e-8) (measured
    1.4e-7)."""
    st, res = exact_loop
    alt = replace(st, control=replace(st.control, solver="ipopt"), nmpc=None)
    other = loop.run_closed_loop(alt)
    a, b = (np.array([r["level"] for r in x["steps"]]) for x in (res, other))
    assert np.max(np.abs(a - b)) <= np.sqrt(IPOPT_OPTIONS["ipopt.tol"])
    assert all(r["controller"]["status"] == "ipopt: Solve_Succeeded" for r in other["steps"][:-1])


def test_mhe_without_noise_recovers_the_orientation(write_scene):
    """Exact data of the model from a start unlike the prior (A_xx - 0.01, A_xy + 0.01): once
    the window has filled, the MHE's orientation is the truth to 1e-6 (measured 8e-10; the
    EKF beside it is still 7e-4 off after 20 samples)."""
    est = 'kind = "mhe"\nwindow = 5\nprocess_noise = 1e-5\nnoise_floor = 1e-4'
    path = small(write_scene, plant="noise = 0.0", horizon=10, est=est)
    sc = load_scene(path, [("control.sample", 10.0)])
    st = setting.read(sc)
    cm = st.cm
    steps = estimator.FilterSteps(cm, st.estimator, st.estimator.window, st.control.horizon)
    mhe = estimator.MHE(cm, st.estimator, 0.0, st.control.sample, steps)
    xi = cm.start() + np.r_[-0.01, 0.0, 0.01, 0.0]
    taus = st.plan["levels"] * cm.base.tau_s
    errors = []
    for k in range(len(taus) - 1):
        xi = np.array(cm.transition(xi, [st.control.sample, taus[k], taus[k + 1]])[0]).ravel()
        e = mhe.observe(taus[k], taus[k + 1], np.array(cm.output(xi, taus[k + 1])[0]).ravel())
        assert e["status"] in estimator.SOLVED
        errors.append(np.max(np.abs(e["xi"][:3] - xi[:3])))
    assert max(errors[st.estimator.window + 2 :]) <= 1e-6
    assert errors[0] > 1e-3  # the prior was wrong: there was something to recover


def test_figure_title_names_the_parameters_run(write_scene, exact_loop):
    """control.png's title: the model's and the plant's parameters, the noise in percent and
    the estimator in words (no code identifiers)."""
    st = setting.read(load_scene(small(write_scene)))
    t = job.title(st)
    assert t.startswith("model $r_g$ = 0.6") and "plant (homogeneous): $r_g$ = 0.55" in t
    assert "1 % noise" in t and t.endswith("moving-horizon estimate")
    assert job.title(exact_loop[0]).endswith("as the model, 0 % noise; true state")


def test_filter_steps_equal_the_textbook_kalman_filter(write_scene):
    """The filter's compiled steps (one CasADi call each) against the Kalman filter written out
    in NumPy from the model's one-sample transition and output: a predict-update step in
    Joseph form, the covariance along a window with zero-length samples at its end, and the
    back-off's prediction along a plan, equal to roundoff."""
    path = small(write_scene, est='kind = "mhe"\nwindow = 4\nestimate = ["rg"]')
    st = setting.read(load_scene(path))
    cm, spec, h = st.cm, st.estimator, st.control.sample
    steps = estimator.FilterSteps(cm, spec, 4, 3)
    rel = 0.02
    rng = np.random.default_rng(3)
    B = rng.normal(size=(cm.n_state, cm.n_state))
    P0 = 1e-4 * (B @ B.T)
    xi0 = cm.start() + np.r_[0.01, -0.005, 0.004, 0.0, 0.0]

    def textbook(xi, P, u, y):
        nxt, F = (np.array(v) for v in cm.transition(xi, u))
        nxt = nxt.ravel()
        Q = np.diag([spec.process_noise**2] * 3
                    + [(spec.strain_noise * abs(nxt[3] - xi[3])) ** 2]
                    + list((1e-4 * cm.theta0) ** 2))  # fmt: skip
        Pm = F @ P @ F.T + Q
        yhat, H = (np.array(v) for v in cm.output(nxt, u[2]))
        yhat = yhat.ravel()
        R = np.diag((rel * np.maximum(np.abs(y), np.abs(yhat)) + 1e-12) ** 2)
        K = Pm @ H.T @ np.linalg.inv(H @ Pm @ H.T + R)
        IKH = np.eye(len(xi)) - K @ H
        return nxt + K @ (y - yhat), IKH @ Pm @ IKH.T + K @ R @ K.T, Pm, nxt

    taus = [0.5, 0.52, 0.55, 0.56]
    U = [[h, taus[k], taus[k + 1]] for k in range(3)]
    Ys = [np.array([0.03, 0.4]) * (1 + 0.1 * k) for k in range(3)]
    # one step: the compiled step from the same (xi, P) as the textbook's
    x1, P1 = textbook(xi0, P0, U[0], Ys[0])[:2]
    Pc, xc = call(steps.kalman, P0, xi0, U[0], Ys[0], rel)
    assert np.allclose(xc.ravel(), x1, rtol=1e-12, atol=1e-14)
    assert np.allclose(Pc, P1, rtol=1e-10, atol=1e-16)
    xs, P = [xi0], P0  # a window's estimates: the textbook filter's
    for k in range(2):
        x, P = textbook(xs[-1], P, U[k], Ys[k])[:2]
        xs.append(x)
    # the window: 3 active samples, the fourth of zero length (no change)
    X = np.c_[np.array(xs[:3]).T, np.zeros(cm.n_state)]
    Um = np.c_[np.array(U).T, [0.0, taus[3], taus[3]]]
    Y = np.c_[np.array(Ys).T, np.zeros(2)]
    P = P0
    for k in range(3):
        P = textbook(X[:, k], P, Um[:, k], Y[:, k])[1]
    Pw = call(steps.covariance, P0, X, Um, Y, rel)[0]
    assert np.allclose(Pw, P, rtol=1e-9, atol=1e-16)
    # the back-off's prediction: no measurements, a zero-length last sample
    g = lambda x: np.array(cm.log_tau_cr(x)).ravel()  # noqa: E731
    Up = np.array([[h, 0.5, 0.52], [h, 0.52, 0.55], [0.0, 0.55, 0.55]]).T
    x, P, want = xi0, P0, []
    for k in range(3):
        want.append(np.sqrt(g(x) @ P @ g(x)))
        if Up[0, k] > 0:
            _, _, P, x = textbook(x, P, Up[:, k], Ys[0])
    want.append(np.sqrt(g(x) @ P @ g(x)))
    got = call(steps.spread, xi0, P0, Up)[0].ravel()
    assert np.allclose(got, want, rtol=1e-10)


def test_plant_stepped_sample_by_sample_equals_one_simulation(write_scene):
    """The plant advanced one ramp at a time is the simulator's run of the whole schedule:
    bit for bit where the schedule starts with a ramp (one code path on one machine), and to
    the integration tolerance where it starts with a hold (which a whole run decides in strain
    space first)."""
    st = setting.read(load_scene(small(write_scene, plant="model = \"layered\"\ncells = 8\n"
                                       "band_width = 0.3\nband_disorder = 0.3")))  # fmt: skip
    ramp = [(0.0, 1.2), (20.0, 1.3), (40.0, 1.25), (60.0, 1.25), (80.0, 1.4)]
    hold = [(0.0, 1.3), (20.0, 1.3), (40.0, 1.25), (60.0, 1.4)]
    for pts in (ramp, hold):
        pl = loop._plant(st, st.plant)
        for (_, a), (tb, b) in zip(pts, pts[1:]):
            pl.apply(tb, a, b)
        sc = pl.scale * st.cm.base.s
        whole = Simulator(pl.setup).run(
            Schedule(pre=pl.stepper.trajectory.level[0], points=tuple((t, sc * v) for t, v in pts))
        )
        a, b = pl.stepper.trajectory.arrays(), whole.arrays()
        if pts is ramp:
            assert all(np.array_equal(a[k], b[k]) for k in a)
        else:
            assert np.allclose(a["x"][-1], b["x"][-1], rtol=0, atol=1e-6)


def test_seeds_make_runs_reproducible(write_scene):
    st = setting.read(load_scene(small(write_scene)))
    a, b = loop.run_closed_loop(st), loop.run_closed_loop(st)
    plain = lambda res: [{k: v for k, v in r.items() if not isinstance(v, dict)}
                         for r in res["steps"]]  # fmt: skip
    assert plain(a) == plain(b)
    other = loop.run_closed_loop(st, replace(st.plant, seed=2))
    assert plain(other)[1]["rate_measured"] != plain(a)[1]["rate_measured"]


def test_closed_loop_keeps_a_mismatched_plant_flowing_where_the_nominal_design_fails(
    write_scene, tmp_path
):
    """Plant r_g = 0.55 under the model r_g = 0.6: the open-loop nominal design is too slow
    for it (the goal is missed), the closed loop reaches the goal by final_time without a jam;
    the files say what ran."""
    res = jamctl.control(small(write_scene))
    s = res.summary
    assert not s["jammed"] and s["goal_reached"] and s["min_true_margin"] > 0
    assert s["estimator_failures"] == 0
    assert not res.comparison["nominal"]["goal_reached"]
    assert set(res.files) == {"control.json", "control.csv", "control.png"}
    keys = {"t_hat", "tau_b", "level", "rate_measured", "rate_estimated", "rate_true",
            "A_p_estimated", "A_p_true", "margin_estimated", "margin_true", "controller",
            "estimator"}  # fmt: skip
    assert keys <= set(res.steps[1])
    prov = res.data["provenance"]
    assert prov["solver"]["plant"]["parameters"]["rg"] == 0.55
    assert prov["solver"]["estimator"]["kind"] == "mhe" and "jamctl" in prov["produced_by"]
    assert np.isfinite(res.column("A_p_estimated")).all()
    out = res.save(tmp_path / "out")
    assert json.loads((out / "control.json").read_text())["summary"]["jammed"] is False


def test_an_infeasible_controller_ocp_falls_back_to_the_safest_move(write_scene):
    """An estimate whose threshold exceeds what level_max can hold with the margin: the SQP
    fails, IPOPT from the same start reports the OCP infeasible, the move is towards level_max
    at the rate bound."""
    st = setting.read(load_scene(small(write_scene)))
    nmpc = NMPC(st.cm, st.control)
    xi = st.cm.start()
    h = [st.control.sample] * st.control.horizon
    m = nmpc.move(xi, 1.3, h, 0.1, backoff=1.0)  # a back-off of 100 %: no level is enough
    assert m["fallback"] and m["status"].startswith("sqp: ")
    assert m["status"].endswith("ipopt: Infeasible_Problem_Detected")
    assert m["levels"][1] == pytest.approx(min(1.6, 1.3 + st.control.rate_max * h[0]))


@pytest.mark.parametrize(
    "key, value, words",
    [
        ("control.horizon", 50, "longer than the remaining time"),
        ("estimator.window", 50, "estimator.window"),
        ("plant.noise", -0.1, "plant.noise"),
        (
            "plant.noise",
            1.0,
            "plant.noise: 1.0 is out of range; allowed: a finite number in [0, 0.5]",
        ),
        ("estimator.estimate", ["beta"], "'beta' is not allowed"),
        ("plant.rg", 0.2, "cannot flow at control.level_max"),
        ("plant.psi_c", 5.0, "cannot reach control.goal_strain = "),
        ("plant.colour", 1, "plant.colour: unknown key"),
        ("control.sample", 7.0, "whole number of samples"),
        ("control.margin", 0.4, "open-loop design on the model is infeasible"),
        ("control.goal_strain", 50.0, "cannot reach control.goal_strain = 50 by"),
    ],
)
def test_bad_control_input_is_one_line_exit_2(write_scene, tmp_path, key, value, words):
    path = small(write_scene)
    out = tmp_path / "out"
    val = json.dumps(value)
    cmd = [sys.executable, "-m", "jamctl", "control", str(path), "--out", str(out)]
    r = subprocess.run([*cmd, "--set", f"{key}={val}"], capture_output=True, text=True)
    assert r.returncode == 2, r.stderr
    assert words in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not out.exists()


@pytest.mark.parametrize(
    "key, value, allowed",
    [
        ("prior_sd", 2.0, "a finite number in (0, 1]"),
        ("prior_sd", 0.0, "a finite number in (0, 1]"),
        ("process_noise", 1e6, "a finite number in [0, 1]"),
        ("parameter_sd", 5.0, "a finite number in (0, 1]"),
        ("strain_noise", 100.0, "a finite number in [0, 10]"),
        ("noise_floor", 0.9, "a finite number in (0, 0.5]"),
    ],
)
def test_estimator_noise_beyond_what_an_orientation_can_be_is_refused(
    write_scene, key, value, allowed
):
    """An sd above 1 of the orientation's components (which lie in [-1, 1]) says nothing."""
    path = small(write_scene)
    with pytest.raises(jamctl.errors.InputError, match=re.escape(f"estimator.{key}: ")) as e:
        setting.read(load_scene(path, [(f"estimator.{key}", value)]))
    assert str(e.value).endswith(f"allowed: {allowed}") and str(path) in str(e.value)


@pytest.mark.parametrize(
    "old, new, words",
    [
        ("rg_range = [0.5, 0.7, 5]", "rg_range = [0.7, 0.5, 5]", "rg_range: allowed: lower <"),
        ("rg_range = [0.5, 0.7, 5]", 'rg_range = "wide"', "rg_range: allowed: [lower, upper"),
        ("rg_range = [0.5, 0.7, 5]", "rg_range = [0.5, 0.7, 5]\nfoo = 1", "foo: unknown"),
    ],
)
def test_the_robust_comparison_is_named_as_the_scene_names_it(write_scene, old, new, words):
    """``[control.robust]`` errors name ``control.robust`` (they once said protocol.robust)."""
    text = (ROOT / "problems" / "control_mismatch.toml").read_text()
    assert old in text
    with pytest.raises(jamctl.errors.InputError, match=rf": control\.robust\.{re.escape(words)}"):
        jamctl.control(write_scene(text.replace(old, new)))


def test_a_kalman_update_that_is_not_finite_keeps_the_last_estimate(write_scene, monkeypatch):
    """An EKF step that breaks down (NaN from a linearisation far off: a plant with mu_1 = 10
    against the model's 45.2 once ended the run in an internal error, NaN in control.json):
    the previous estimate is kept and the sample's status says so; beside an MHE, the baseline's
    A_p is null there."""
    st = setting.read(load_scene(small(write_scene)))
    cm, spec, h = st.cm, st.estimator, st.control.sample
    steps = estimator.FilterSteps(cm, spec, spec.window, st.control.horizon)
    ekf = estimator.EKF(cm, spec, 0.01, h, steps)
    tau = st.plan["levels"][0] * cm.base.tau_s
    y = np.array(cm.output(cm.start(), tau)[0]).ravel()
    before = ekf.xi.copy()
    monkeypatch.setattr(estimator.EKF, "kalman", lambda self, xi, P, *a: (xi * np.nan, P))
    e = ekf.observe(tau, tau, y)
    assert e["status"].startswith("failed: the Kalman update was not finite")
    np.testing.assert_array_equal(e["xi"], before)
    mhe = estimator.MHE(cm, spec, 0.01, h, steps)
    assert mhe.observe(tau, tau, y)["ekf_xi"] is None


def test_a_plant_that_finishes_within_one_sample_is_refused(write_scene):
    """plant mu_1 = 1e-7: the whole reversal takes 2e-7 at level_max;
    its open-loop runs once sheared it by ~1e9 and ran for hours (the small scene: a sample 20)."""
    with pytest.raises(jamctl.errors.InputError, match="within one control.sample = 20: the loop"):
        jamctl.control(load_scene(small(write_scene), [("plant.mu_1", 1e-7)]))


def test_a_spread_with_a_plant_faster_than_one_sample_is_refused_before_any_run(write_scene):
    """--plants with plant.spread mu_1 = [1e-7, 2e-7]: each draw's whole reversal takes far
    less than a sample; such a run once went on for hours. Refused before any run, naming the
    draw."""
    path = small(write_scene, plant="rg = 0.55\nnoise = 0.01\n[plant.spread]\n"
                 "mu_1 = [1e-7, 2e-7]")  # fmt: skip
    st = setting.read(load_scene(path))
    with pytest.raises(jamctl.errors.InputError,
                       match=r"plant.spread: draw 0 \(mu_1 = 1.\d+e-07\) .* within one "
                       "control.sample = 20"):  # fmt: skip
        job.plants_to_run(st, 2, False)


def test_set_reaches_a_nested_table_such_as_the_plants_spread(write_scene):
    """``--set plant.spread.rg=[0.5, 0.6]`` sets the spread (it was refused as an unknown
    table); a key below a value that is not a table is refused, naming it."""
    path = small(write_scene)
    st = setting.read(load_scene(path, [("plant.spread.rg", [0.5, 0.6])]))
    assert st.plant.spread == {"rg": (0.5, 0.6)}
    with pytest.raises(jamctl.errors.InputError, match=r"plant.noise: must be a table"):
        load_scene(path, [("plant.noise.x", 1.0)])
    with pytest.raises(jamctl.errors.InputError, match=r"--set plant..rg: unknown table"):
        load_scene(path, [("plant..rg", 0.5)])


def test_codegen_without_a_compiler_says_so(write_scene, monkeypatch):
    monkeypatch.setattr(job, "compiler", lambda: None)
    with pytest.raises(jamctl.errors.InputError, match="no C compiler"):
        jamctl.control(small(write_scene), codegen=True)


@pytest.mark.skipif(codegen.compiler() is None, reason="no C compiler")
def test_generated_code_gives_the_interpreted_moves(write_scene, tmp_path, monkeypatch):
    """Generated, compiled and loaded C (unoptimised here: it compiles in seconds) makes the
    same moves as the interpreted NLP functions; what the compiler wrote is gone, and nothing
    was written to the working directory."""
    path = small(write_scene, horizon=2, est='kind = "mhe"\nwindow = 2')
    scene = load_scene(path, [("control.codegen_flags", "-O0")])
    cwd, tmp = tmp_path / "cwd", tmp_path / "tmp"
    cwd.mkdir(), tmp.mkdir()
    monkeypatch.chdir(cwd)
    monkeypatch.setattr(codegen.tempfile, "tempdir", str(tmp))
    res = jamctl.control(scene, codegen=True)
    assert list(cwd.iterdir()) == [] and list(tmp.iterdir()) == []
    cg = res.data["codegen"]
    assert cg["max_move_difference"] <= job.CODEGEN_TOL
    assert cg["speed_up"] > 0 and cg["plant_sample_median_s"] > 0
    assert cg["generated_over_plant_sample"] == pytest.approx(
        cg["per_step_median_s"]["generated"] / cg["plant_sample_median_s"], rel=1e-12
    )


def test_bench_control_times_interpreted_and_generated_decisions(write_scene, tmp_path):
    """``jamctl bench control`` on a small scene (unoptimised C, one pair of runs): the two
    decisions, the plant's sample, their ratios and the moves' agreement are written, and the
    documentation's table is generated from that file."""
    import importlib.util

    from jamctl.bench import control as bench

    path = small(write_scene, horizon=2, est='kind = "mhe"\nwindow = 2')
    path.write_text(path.read_text().replace("[control]\n", '[control]\ncodegen_flags = "-O0"\n'))
    res = bench.run(tmp_path, repeats=1, quiet=True, scenes=(path,))
    sc = res[path.stem]
    for kind in ("interpreted", "generated"):
        r = sc[kind]
        assert 0 < r["controller_s"] < r["decision_s"] and r["plant_sample_s"] > 0
        assert r["decision_over_plant_sample"] == [r["decision_s"] / r["plant_sample_s"]] * 3
    assert sc["speed_up"][1] == pytest.approx(
        sc["interpreted"]["decision_s"] / sc["generated"]["decision_s"]
    )
    assert sc["max_move_difference"] <= job.CODEGEN_TOL
    assert (tmp_path / "bench_control.json").is_file() and "date" in res["measured_on"]
    spec = importlib.util.spec_from_file_location("ref", ROOT / "docs" / "_ext" /
                                                  "jamctl_reference.py")  # fmt: skip
    ref = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ref)
    table = ref.control_table(tmp_path / "bench_control.json")
    assert f"| `{path.stem}` (homogeneous) | generated |" in table


def test_plants_from_the_spread_run_in_processes_as_in_series(write_scene):
    path = small(write_scene, plant="rg = 0.55\nnoise = 0.01\n[plant.spread]\n"
                 "rg = [0.5, 0.7]")  # fmt: skip
    st = setting.read(load_scene(path))
    a = job.run_plants(st, job.plants_to_run(st, 2, False), "serial", None, None, True)
    b = job.run_plants(st, job.plants_to_run(st, 2, False), "processes", 2, None, True)
    assert a["records"] == b["records"] or _same_but_times(a["records"], b["records"])
    s = a["summary"]
    assert set(s) >= {"closed_loop", "nominal"} and s["closed_loop"]["jammed"] == 0
    assert [r["parameters"]["rg"] for r in a["records"]] == [d["rg"] for d in job.draws(st, 2)]
    # plants.csv: every row as long as the header, each column the record's value (its rows
    # once carried goal_reachable under no header, every later column shifted by one)
    cols, rows = job._plants_table(a)
    for rec, row in zip(a["records"], rows):
        assert len(row) == len(cols)
        cell = dict(zip(cols, row))
        assert cell["rg"] == rec["parameters"]["rg"]
        assert cell["goal_reachable"] == rec["goal_reachable"]
        for strategy in ("closed_loop", "nominal"):
            for k in ("jammed", "goal_reached", "work", "min_true_margin"):
                assert cell[f"{strategy}_{k}"] == rec[strategy][k]
        assert cell["closed_loop_A_p_max_error"] == rec["closed_loop"]["A_p_max_error"]
        assert cell["closed_loop_ekf_A_p_max_error"] == rec["closed_loop"]["ekf_A_p_max_error"]
    errs = [r["closed_loop"]["A_p_max_error"] for r in a["records"]]
    est = s["estimation"]["A_p_max_error"]
    assert est["median"] == pytest.approx(float(np.median(errs)), rel=1e-15)
    assert est["largest"] == max(errs) and est["plants"] == 2
    assert est["within_0.01"] == sum(e <= 0.01 for e in errs)


def _same_but_times(a, b):
    def strip(rs):
        return [{**r, "closed_loop": {k: v for k, v in r["closed_loop"].items()
                                      if k != "per_step_median_s"}} for r in rs]  # fmt: skip

    return strip(a) == strip(b)


def test_plants_drawn_from_a_calibration_follow_its_covariance(write_scene, tmp_path):
    """``[plant.spread] calibration = ...``: normal draws with the fit's means and covariance
    (500 draws: the sample means within 4 standard errors, the correlation within 0.1), beside
    a uniform range."""
    fit = {"parameters": {"psi_c": {"value": 0.8, "stderr": 0.02},
                          "eta_c": {"value": 0.7, "stderr": 0.01}},
           "correlation": [[1.0, 0.6], [0.6, 1.0]]}  # fmt: skip
    (tmp_path / "fit.json").write_text(json.dumps(fit))
    path = small(write_scene, plant=f'noise = 0.01\n[plant.spread]\nrg = [0.5, 0.7]\n'
                 f'calibration = "{tmp_path / "fit.json"}"')  # fmt: skip
    st = setting.read(load_scene(path))
    d = job.draws(st, 500)
    psi, eta, rg = (np.array([x[k] for x in d]) for k in ("psi_c", "eta_c", "rg"))
    assert abs(psi.mean() - 0.8) < 4 * 0.02 / np.sqrt(500)
    assert abs(eta.mean() - 0.7) < 4 * 0.01 / np.sqrt(500)
    assert abs(np.corrcoef(psi, eta)[0, 1] - 0.6) < 0.1
    assert 0.5 <= rg.min() and rg.max() <= 0.7
    assert job.draws(st, 3) == job.draws(st, 3)  # seeded


def test_a_missing_calibration_of_the_spread_is_refused_before_any_solve(write_scene):
    """``jamctl control --plants`` with ``calibration = "nofile.json"``: one line naming the
    scene, the key and the path it looked for, exit 2, before the scene's own plant is run
    (it once ran the whole closed loop first, then failed without the key)."""
    path = small(write_scene, plant='noise = 0.01\n[plant.spread]\ncalibration = "nofile.json"')
    out = path.parent / "out"
    r = subprocess.run([sys.executable, "-m", "jamctl", "control", str(path), "--out", str(out),
                        "--plants", "2"], capture_output=True, text=True)  # fmt: skip
    err = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(err) == 1, err
    assert "plant.spread.calibration" in err[0] and "nofile.json" in err[0]
    assert str(path) in err[0] and not out.exists()
    assert "closed loop" not in r.stdout + r.stderr


def test_a_spread_end_out_of_range_names_the_spread_key(write_scene):
    """A range end no plant may have: the error names plant.spread.rg and the end (it named
    parameters.rg after plant.spread.rg)."""
    path = small(write_scene, plant="noise = 0.01\n[plant.spread]\nrg = [0.45, 1.5]")
    with pytest.raises(jamctl.errors.InputError) as e:
        setting.read(load_scene(path))
    assert str(e.value).endswith(": plant.spread.rg: 1.5 is out of range; allowed: a finite "
                                 "number in (-1, 1)")  # fmt: skip


@pytest.mark.parametrize("n", ["0", "-1"])
def test_plants_out_of_range_names_the_flag(write_scene, n):
    path = small(write_scene)
    r = subprocess.run([sys.executable, "-m", "jamctl", "control", str(path), "--out",
                        str(path.parent / "out"), "--plants", n], capture_output=True,
                       text=True)  # fmt: skip
    assert r.returncode == 2
    assert r.stderr == f"jamctl: error: --plants: {n} is out of range; allowed: an integer >= 1\n"


@settings(
    max_examples=3,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(rg=st.floats(0.45, 0.75), psi_c=st.floats(0.72, 0.98), eta_c=st.floats(0.63, 0.95),
       noise=st.floats(0.0, 0.03))  # fmt: skip
def test_property_a_closed_loop_never_reports_an_impossible_number(write_scene, rg, psi_c, eta_c,
                                                                   noise):  # fmt: skip
    """A plant unlike the model: inside the admissible set every reported quantity is finite
    (tractions within the actuator's bounds, orientations in [0, 1], margins and work finite)
    and the summary's jam is the plant record's; a plant outside the set, or one that no
    traction within the bounds keeps flowing or brings to the goal in time, is refused in one
    line before the loop runs."""
    from jamctl.errors import InputError
    from jamctl.model import admissible
    from jamctl.model.equations import shape_vector

    keys = {"psi_c": psi_c, "eta_c": eta_c}
    inside = admissible.violation(rg, shape_vector(keys)) is None
    plant = f"rg = {rg!r}\npsi_c = {psi_c!r}\neta_c = {eta_c!r}\nnoise = {noise!r}\nseed = 3"
    path = small(write_scene, plant=plant, horizon=3, est='kind = "mhe"\nwindow = 2',
                 name="prop.toml")  # fmt: skip
    try:
        res = jamctl.control(path)
    except InputError as e:  # outside the set; or a plant no traction in bounds keeps flowing
        assert "\n" not in str(e)
        said = ("cannot flow at control.level_max", "cannot reach control.goal_strain")
        assert ("eta" in str(e)) if not inside else any(w in str(e) for w in said)
        return
    assert inside
    steps, s = res.data["steps"], res.data["summary"]
    for r in steps:
        assert 1.0 - 1e-9 <= r["level"] <= 1.6 + 1e-9
        assert 0 <= r["A_p_estimated"] <= 1 and 0 <= r["A_p_true"] <= 1
        assert math.isfinite(r["margin_estimated"]) and math.isfinite(r["margin_true"])
    assert math.isfinite(s["work"]) and s["work"] > 0 and math.isfinite(s["min_true_margin"])
    assert s["jammed"] == (s["t_jam"] is not None)


def test_fallbacks_are_reported_with_their_samples_and_reason(capsys):
    from jamctl.cli import _control_status

    steps = [{"t_hat": 10.0 * k, "controller": {"fallback": k in (0, 3),
              "status": "sqp: Search_Direction_Becomes_Too_Small; ipopt: Infeasible_Problem_"
                        "Detected"}} for k in range(7)]  # fmt: skip
    summary = {"fallbacks": 2, "estimator_failures": 0, "jammed": False, "goal_reached": True}
    assert _control_status({"summary": summary, "steps": steps}) == 0
    err = capsys.readouterr().err
    assert (
        "no solution at 2 of 6 samples (t_hat = 0, 30; ipopt: Infeasible_Problem_Detected)" in err
    )


@pytest.mark.slow
def test_failed_plans_print_no_casadi_warnings(tmp_path):
    """With a model error of 0.5 per sample the back-off asks for more than level_max at every
    sample and IPOPT ends every rescue at its iteration limit; CasADi then computed the unused
    multipliers of the parameters at a NaN point and printed "Failed to calculate multipliers"
    (6 times in this run, ~4 min) before jamctl's one-line report of the fallbacks."""
    r = subprocess.run([sys.executable, "-m", "jamctl", "control", "control_mismatch", "--out",
                        str(tmp_path / "o"), "--quiet", "--set", "estimator.process_noise=0.5"],
                       capture_output=True, text=True, timeout=1200)  # fmt: skip
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 0 and len(lines) == 1, r.stderr
    assert "the controller's OCP had no solution at 60 of 60 samples" in lines[0]
