"""Traction protocol design: optimality, baselines, verification, infeasibility, two methods."""

import json
import re
import subprocess
import sys
import warnings

import numpy as np
import pytest
from conftest import PROBLEMS

import jamctl
from jamctl.io.scene import load_scene
from jamctl.solvers import protocol as P


def problem(name="protocol_least_work", method="collocation", **over):
    sc = load_scene(PROBLEMS / f"{name}.toml")
    sc.protocol.update(over)
    return P.problem_from_scene(sc, method)


@pytest.fixture(scope="module")
def least_work():
    prob = problem(intervals=20)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = P.solve(prob)
        base = P.baselines(prob, res["facts"])
    return prob, res, base


def _simulate(prob, f, z0f, F, levels, T):
    """Work, final strain and minimum margin of a schedule (nodes) with the model's ODE."""
    x, work, gam, worst = prob.a0, 0.0, 0.0, np.inf
    tcr = P._cell(prob)[2]
    h = T / (len(levels) - 1)
    for k in range(len(levels) - 1):
        worst = min(worst, levels[k] * prob.tau_s / float(tcr(x)) - 1)
        r = F(x0=x, p=[h, levels[k] * prob.tau_s, levels[k + 1] * prob.tau_s])
        x = np.array(r["xf"]).ravel()
        gam += float(r["qf"][0])
        work += float(r["qf"][1])
    return work, gam, min(worst, levels[-1] * prob.tau_s / float(tcr(x)) - 1)


def test_optimum_beats_brute_force_ramps_and_constant_baselines(least_work):
    """Brute force over linear ramps level(t) = a + b t, simulated by adaptive CVODES: no
    feasible one beats the optimum."""
    from dataclasses import replace

    prob, res, base = least_work
    assert res["success"]
    f, z0f, _ = P._cell(prob)
    F = P._shooting_integrator(replace(prob, shooting="cvodes"), f, z0f)
    t = np.linspace(0, prob.T, prob.K + 1)
    best = np.inf
    for a in np.linspace(1.15, 1.45, 13):
        for b in np.linspace(-prob.rate_max, prob.rate_max, 9) * 0.1:
            lv = a + b * t
            if lv.min() < prob.level_min or lv.max() > prob.level_max:
                continue
            w, g, m = _simulate(prob, f, z0f, F, lv, prob.T)
            if g >= prob.gamma_goal and m >= prob.margin:
                best = min(best, w)
    assert np.isfinite(best)
    assert res["value"] <= best * (1 + 1e-6)
    assert res["value"] <= base["constant_on_time"]["value"]
    # the just-safe constant misses the time budget here, so it does not bound the optimum
    assert not base["constant_just_safe"]["meets_time_budget"]


def test_constant_baselines_are_feasible(least_work):
    prob, res, base = least_work
    for name in ("constant_just_safe", "constant_on_time"):
        b = base[name]
        T = b["T"]
        v = P.verify(prob, np.linspace(0, T, 11), np.full(11, b["level"]))
        assert not v["jammed"] and v["gamma_final"] >= prob.gamma_goal * (1 - 1e-5)
        assert (
            v["min_margin"] >= prob.margin - 1e-3
            or name == "constant_on_time"
            and not b["respects_margin"]
        )


def test_designed_schedule_is_verified_and_unsafe_one_is_caught(least_work):
    prob, res, _ = least_work
    v = P.verify(prob, res["times"], res["levels"])
    assert v["verified"] and v["min_margin"] >= prob.margin - prob.verify_slack
    thr = res["facts"]["threshold_max"]
    bad = P.verify(prob, res["times"], np.full(len(res["times"]), 0.995 * thr))
    assert not bad["verified"] and bad["min_margin"] < prob.margin
    assert bad["jammed"] or bad["gamma_final"] < prob.gamma_goal
    # a traction below tau_cr at once (1.0 tau_cr^s: after the reversal tau_cr is 1.05 of it
    # with the coupling) never sets the layer flowing: jammed at t = 0 and reported so (a jam
    # at t = 0 was once left out, "jammed": false beside a strain of 0)
    rest = P.verify(prob, res["times"], np.full(len(res["times"]), 1.0))
    assert rest["jammed"] and rest["gamma_final"] == 0.0 and not rest["verified"]


def test_multiple_shooting_and_collocation_agree():
    pa = problem(intervals=12, method="collocation")
    pb = problem(intervals=12, method="multiple-shooting")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ra, rb = P.solve(pa), P.solve(pb)
    assert ra["success"] and rb["success"]
    assert ra["value"] == pytest.approx(rb["value"], rel=1e-5)
    np.testing.assert_allclose(ra["levels"], rb["levels"], atol=1e-3)


def test_rk4_shooting_converges_to_the_adaptive_one():
    """Multiple shooting with RK4 steps (the default) against adaptive CVODES (rtol 1e-10) on
    the same intervals: the designs agree to the RK4 error, which falls as h^4 (the value's
    difference at 1, 2 and 4 steps: 4.9e-5, 2.9e-6, 1.7e-7 at 12 intervals)."""
    pc = problem(intervals=12, method="multiple-shooting", shooting="cvodes")
    ref = P.solve(pc)
    diffs = []
    for m in (1, 2, 4):
        r = P.solve(problem(intervals=12, method="multiple-shooting", shooting_steps=m))
        assert r["success"] and ref["success"]
        diffs.append(abs(r["value"] - ref["value"]) / ref["value"])
        np.testing.assert_allclose(r["levels"], ref["levels"], atol=100 * diffs[-1])
    assert diffs[2] < 1e-6
    assert diffs[0] / diffs[1] > 10 and diffs[1] / diffs[2] > 10  # order > 3.3: RK4's h^4


def test_warm_start_needs_fewer_iterations(least_work):
    prob, res, _ = least_work
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        again = P.solve(prob, warm=res)
    assert again["value"] == pytest.approx(res["value"], rel=1e-7)
    assert again["iterations"] < res["iterations"]


def test_infeasible_problems_are_explained_in_one_line():
    with pytest.raises(
        P.Infeasible,
        match=r"traction bound 1.15 is below the jamming threshold "
        r"1.223",
    ):
        P.solve(problem(level_max=1.15))
    with pytest.raises(P.Infeasible, match="time budget 100 is shorter than the fastest"):
        P.solve(problem(final_time=100.0))


def test_unjamming_protocol_from_the_jammed_state():
    prob = problem("protocol_unjam", intervals=16)
    assert prob.start_jammed and prob.s == -1.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = P.solve(prob)
    v = P.verify(prob, res["times"], res["levels"])
    assert res["success"] and v["verified"]
    # the Letter's second reversal (constant 1.1 in the reversed direction) is feasible too
    letter = P.verify(prob, np.linspace(0, prob.T, 9), np.full(9, 1.1))
    assert not letter["jammed"]


def test_cli_protocol_contract(tmp_path):
    out = tmp_path / "p"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "jamctl.cli",
            "protocol",
            str(PROBLEMS / "protocol_least_time.toml"),
            "--out",
            str(out),
            "--quiet",
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr
    d = json.loads((out / "protocol.json").read_text())
    assert {
        "objective",
        "value",
        "baselines",
        "schedule",
        "verified",
        "min_margin",
        "solver",
    } <= set(d)
    assert {"status", "iterations", "wall_s"} <= set(d["solver"])
    assert d["verified"] and d["value"] < d["baselines"]["constant_just_safe"]
    assert d["schedule"][0] == pytest.approx([0.0, 1.1], abs=1e-12)
    assert (out / "protocol.csv").exists() and (out / "protocol.png").exists()


def test_start_from_the_jammed_state_of_an_earlier_run(tmp_path, write_scene):
    """start = "run": the state a jamctl run left at jamming equals the strain-space one."""
    out = tmp_path / "fig4"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "jamctl.cli",
            "run",
            str(PROBLEMS / "fig4_double_reversal.toml"),
            "--out",
            str(out),
            "--quiet",
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr
    text = (
        (PROBLEMS / "protocol_unjam.toml")
        .read_text()
        .replace(
            'start = "jammed"        # the state a reversal at start_level jammed in',
            f'start = "run"\nstart_run = "{out / "summary.json"}"\nstart_case = "1.1"',
        )
        .replace("start_level = 1.1\n", "")  # the run's case gives it (refused beside it)
    )
    from_run = P.problem_from_scene(load_scene(write_scene(text)))
    from jamctl.solvers.critical import Reversal

    g_jam = json.loads((out / "summary.json").read_text())["cases"][0]["gamma_jam"]
    np.testing.assert_allclose(from_run.a0, Reversal(0.6).state(g_jam), atol=1e-7)
    # the run stops at the jam criterion, just before gamma_cr (the "jammed" start)
    np.testing.assert_allclose(from_run.a0, problem("protocol_unjam").a0, atol=2e-4)
    assert from_run.start_jammed and from_run.s == -1.0 and from_run.start_level == 1.1
    bad = text.replace('start_case = "1.1"', 'start_case = "9.9"')
    with pytest.raises(Exception, match="start_case"):
        P.problem_from_scene(load_scene(write_scene(bad, "bad.toml")))
    # a run of another model jams elsewhere: refused for every key that decides it (the
    # coupling and psi_c were accepted, and the protocol started from a foreign state)
    for k, val in (("normal_stress_coupling", False), ("psi_c", 0.7), ("rg", 0.5)):
        with pytest.raises(jamctl.InputError, match=rf"that run has {k} = .*, this scene {k} = "
                           f"{val}; allowed: a run of the same model"):  # fmt: skip
            P.problem_from_scene(load_scene(write_scene(text, "other.toml"), [(k, val)]))


@pytest.mark.parametrize("name", ["protocol_least_work", "protocol_least_time", "protocol_unjam"])
def test_methods_agree_on_every_bundled_scene(name):
    """Multiple shooting converges on every bundled protocol scene (as bundled: K = 40) and
    agrees with collocation to 1e-5; both designs verify."""
    import jamctl

    path = PROBLEMS / f"{name}.toml"
    col = jamctl.design_protocol(path, method="collocation")
    ms = jamctl.design_protocol(path, method="multiple-shooting")
    for r in (col, ms):
        assert r["solver"]["status"] == "Solve_Succeeded" and r["verified"], r["solver"]
    assert ms["value"] == pytest.approx(col["value"], rel=1e-5)
    np.testing.assert_allclose(
        [lv for _, lv in ms["schedule"]], [lv for _, lv in col["schedule"]], atol=2e-3
    )


def test_failed_solve_writes_nothing(tmp_path, capsys, monkeypatch):
    """An IPOPT failure is one line, exit 3, and no protocol.json that could look like success
    (the real solve's status replaced by a failure status, as IPOPT returns it)."""
    from jamctl.cli import main
    from jamctl.solvers.protocol import job

    orig = P.solve

    def starved(prob, warm=None):
        res = orig(prob, warm)
        res["status"] = "Maximum_Iterations_Exceeded"
        return res

    monkeypatch.setattr(job, "solve", starved)
    rc = main(["protocol", str(PROBLEMS / "protocol_unjam.toml"), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 3 and len(err) == 1 and "no result written" in err[0]
    assert not (tmp_path / "o").exists()


def test_protocol_starts_from_a_runs_jammed_state(tmp_path):
    """``start = "run"``: the jammed state an earlier homogeneous run left (its summary.json),
    and that case's level as the start level; the design verifies."""
    import jamctl

    jamctl.simulate(jamctl.load_scene(PROBLEMS / "fig4_double_reversal.toml")).save(tmp_path / "r")
    scene = tmp_path / "p.toml"
    scene.write_text(
        'description = "restart the 1.1 jam"\nkind = "protocol"\n[protocol]\nstart = "run"\n'
        'start_run = "r/summary.json"\nstart_case = "1.1"\nfinal_time = 800.0\nintervals = 12\n'
    )
    prob = P.problem_from_scene(jamctl.load_scene(scene))
    assert prob.start_jammed and prob.start_level == 1.1 and prob.s == -1.0
    res = P.solve(prob)
    assert res["status"] == "Solve_Succeeded"
    assert P.verify(prob, res["times"], res["levels"])["verified"]


def test_a_real_ipopt_failure_is_one_line(tmp_path, capfd):
    """A genuine IPOPT failure: a problem the checks before the solve cannot refuse (the start
    level fixed and the rate bound so low that the goal cannot be reached in time, while the time
    budget is above the fastest reversal at level_max) ends in Infeasible_Problem_Detected:
    exit 3, one line, no CasADi warning flood, nothing written."""
    from jamctl.cli import main

    sets = ["protocol.level_start=1.3", "protocol.rate_max=1e-4", "protocol.final_time=150"]
    args = ["protocol", str(PROBLEMS / "protocol_least_work.toml"), "--method", "collocation"]
    for s in sets:
        args += ["--set", s]
    rc = main(args + ["--out", str(tmp_path / "o"), "--quiet"])
    out, err = capfd.readouterr()
    assert rc == 3 and "IPOPT Infeasible_Problem_Detected" in err, err
    assert len(err.strip().splitlines()) == 1 and "WARNING" not in out + err
    assert not (tmp_path / "o").exists()


def test_default_method_falls_back_to_shooting(monkeypatch):
    """With the default method, a collocation failure is retried by multiple shooting, and the
    result says so: the same design as multiple shooting asked for. (Collocation's failure is
    made here, as IPOPT reports one: since the simple bounds are IPOPT's variable bounds no
    bundled scene makes collocation fail where shooting converges.)"""
    from jamctl.solvers.protocol import job

    orig = P.solve

    def collocation_fails(prob, warm=None):
        res = orig(prob, warm)
        if prob.method == "collocation":
            res["status"] = "Restoration_Failed"
        return res

    monkeypatch.setattr(job, "solve", collocation_fails)
    scene = load_scene(PROBLEMS / "protocol_unjam.toml", [("protocol.intervals", 12)])
    d = jamctl.design_protocol(scene)
    assert d["solver"]["method"] == "multiple-shooting" and d.verified
    assert d["solver"]["fallback_from"]["status"] == "Restoration_Failed"
    assert d.value == jamctl.design_protocol(scene, method="multiple-shooting").value


@pytest.mark.parametrize(
    "content, what",
    [
        ("[1, 2]", "not a simulation summary (no cases)"),
        ('{"cases": [1]}', "not a simulation summary (no cases)"),
        ('{"cases": [{"label": "1.1", "A_at_jam": [[1, 0], [0, 1]]}], "parameters": {"rg": 0.6}}',
         "A_at_jam: allowed: a 3x3 list of numbers"),
        ('{"cases": [{"label": "1.1", "A_at_jam": [[0.7, 0, 0], [0, 0.2, 0], [0, 0, 0.1]], '
         '"tau_b_ratio": "x"}], "parameters": {"rg": 0.6}}', "tau_b_ratio: 'x' is not"),
    ],
)  # fmt: skip
def test_a_start_run_summary_is_validated_before_use(tmp_path, content, what):
    (tmp_path / "run.json").write_text(content)
    scene = tmp_path / "s.toml"
    scene.write_text('description = "from a run"\nkind = "protocol"\n[protocol]\nstart = "run"\n'
                     'start_run = "run.json"\nstart_case = "1.1"\n')  # fmt: skip
    with pytest.raises(jamctl.InputError, match=re.escape(what)):
        jamctl.design_protocol(scene)


@pytest.mark.parametrize("start, given, what", [
    ("steady", 'start_run = "run.json"', 'start_run: applies with start = "run" only'),
    ("steady", "start_level = 1.1", 'start_level: applies with start = "jammed" only'),
    ("jammed", 'start_case = "1.1"', 'start_case: applies with start = "run" only'),
    ("run", 'start_run = "run.json"\nstart_case = "1.1"\nstart_level = 1.2',
     'start_level: applies with start = "jammed" only'),
])  # fmt: skip
def test_a_start_option_the_start_ignores_is_refused(tmp_path, start, given, what):
    """start_run beside start = "steady" (or start_level beside "run", which takes the run's
    level) was silently ignored."""
    scene = tmp_path / "s.toml"
    scene.write_text(f'description = "d"\nkind = "protocol"\n[protocol]\nstart = "{start}"\n'
                     f"{given}\n")  # fmt: skip
    with pytest.raises(jamctl.InputError, match=re.escape(what)):
        P.problem_from_scene(load_scene(scene))


@pytest.mark.parametrize("method", ["collocation", "multiple-shooting"])
def test_a_design_adds_its_constraints_by_kind_not_by_node(monkeypatch, method):
    """Opti's ``subject_to`` costs 0.5-1.6 ms a call whatever its size: the transcription adds
    the same few vector constraints however many intervals it has (one call per node and
    collocation point once cost a control scene 5 s of its 17)."""
    import casadi as ca

    from jamctl.solvers.protocol import transcription

    calls = []
    subject_to = ca.Opti.subject_to
    monkeypatch.setattr(
        ca.Opti, "subject_to", lambda self, *a: calls.append(1) or subject_to(self, *a)
    )

    class Built(Exception):
        pass

    def stop(opti, expand=False):  # the NLP is built: count its rows, solve nothing
        raise Built(opti.ng)

    monkeypatch.setattr(transcription, "solve_ipopt", stop)
    counts = {}
    for K in (8, 16):
        calls.clear()
        with pytest.raises(Built) as built:
            transcription.solve(problem(intervals=K, method=method))
        counts[K] = (len(calls), built.value.args[0])
    assert counts[8][0] == counts[16][0] <= 12, counts
    assert counts[16][1] > counts[8][1]  # twice the rows, the same calls


def test_a_zero_margin_has_no_just_safe_constant_and_writes_finite_numbers():
    """At a margin of 0 the just-safe constant is the threshold itself, where the flow stops at
    the threshold's peak: it never reaches the goal (its time was inf, and protocol.json could
    not be written). It is left out; the design and the on-time constant remain."""
    import math

    scene = jamctl.load_scene("protocol_least_work", {"protocol.margin": 0.0})
    design = jamctl.design_protocol(scene)
    data = json.loads(design.files["protocol.json"])
    assert "constant_just_safe" not in data["baselines"] and "constant_on_time" in data["baselines"]
    assert data["verified"] and all(math.isfinite(v) for v in data["baselines"].values())


def test_a_failed_verification_says_what_failed(capsys):
    """The verdict named the margin and the jam but not the goal, so a schedule that fell
    short of the strain (collocation degree 2 on 12 intervals: 4.971 of 5) read as failing
    for no reason."""
    from jamctl.cli import _protocol_status

    res = {"solver": {"status": "Solve_Succeeded"}, "verified": False, "min_margin": 0.0929,
           "margin": 0.02, "gamma_reached": 4.971, "gamma_goal": 5.0,
           "jammed_in_verification": False}  # fmt: skip
    assert _protocol_status(res) == 4
    assert ("(min margin 0.0929 of the 0.02 required, gamma 4.971 of the goal 5, jammed False)"
            in capsys.readouterr().err)  # fmt: skip
    scen = [{"label": "rg=0.5", "verified": False, "min_margin": 0.01, "gamma_reached": 5.0,
             "gamma_goal": 5.0, "jammed": True}, {"label": "rg=0.6", "verified": True}]  # fmt: skip
    assert _protocol_status({**res, "scenarios": scen}) == 4
    err = capsys.readouterr().err
    assert "on 1 of 2 scenarios: rg=0.5 (min margin 0.01, gamma 5 of 5, jammed True)" in err
