"""Robust protocol design (issue 15): one schedule for a spread of shapes, verified on every
scenario and midpoint, beside the nominal design that fails on part of the spread."""

import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import PROBLEMS

import jamctl
from jamctl.errors import InputError

SCENE = PROBLEMS / "protocol_robust.toml"


@pytest.fixture(scope="module")
def design():
    # the bundled scene at 12 control intervals (30 in the file): the same problem, faster
    return jamctl.design_protocol(jamctl.load_scene(SCENE, {"protocol.intervals": 12}))


def test_robust_design_verifies_on_every_scenario_and_midpoint(design):
    d = design.data
    labels = [s["label"] for s in d["scenarios"]]
    assert len(labels) == 9 and sum(s["midpoint"] for s in d["scenarios"]) == 4
    assert d["verified"] and all(s["verified"] for s in d["scenarios"])
    assert all(s["min_margin"] >= d["margin"] - 1e-3 for s in d["scenarios"])
    assert all(s["gamma_reached"] >= s["gamma_goal"] * (1 - 1e-3) for s in d["scenarios"])
    assert d["value"] == pytest.approx(max(d["value_per_scenario"]), rel=1e-6)  # worst case


def test_nominal_design_fails_on_part_of_the_spread(design):
    nom = design.data["nominal"]
    failed = [s["label"] for s in nom["scenarios"] if not s["verified"]]
    assert not nom["verified"] and "rg=0.5" in failed and "rg=0.6" not in failed
    assert any(s["jammed"] for s in nom["scenarios"])


def test_no_single_schedule_is_explained_before_ipopt(tmp_path):
    out = tmp_path / "o"
    r = subprocess.run(
        [sys.executable, "-m", "jamctl.cli", "protocol", str(SCENE), "--out", str(out),
         "--set", "protocol.level_max=1.2"], capture_output=True, text=True,
    )  # fmt: skip
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "infeasible: scenario rg=0.5 needs" in r.stderr and not out.exists()


def test_bad_robust_tables_are_one_line_errors(write_scene):
    text = SCENE.read_text().replace('aggregate = "worst"', 'aggregate = "median"')
    with pytest.raises(InputError, match="protocol.robust.aggregate"):
        jamctl.design_protocol(jamctl.load_scene(write_scene(text)))
    text = SCENE.read_text().replace("midpoints = true", "mid = true")
    with pytest.raises(InputError, match="protocol.robust.mid: unknown"):
        jamctl.design_protocol(jamctl.load_scene(write_scene(text)))


@pytest.mark.parametrize("line, over, match", [
    ("sets = [{psi_c = 0.9}, {mu_s = -0.5}]", {},
     r"protocol.robust.sets\[1\].mu_s: -0.5 is out of range; allowed: a finite number > 0"),
    ("sets = [{rg = 1.5}]", {}, r"protocol.robust.sets\[0\].rg: 1.5 is out of range"),
    ("sets = [{eta_c = 1.5}]", {}, r"protocol.robust.sets\[0\]: eta = 1.797.*admissible: 0 <= eta"),
    ("rg = [0.6, 0.99]", {"eta_c": 0.8}, r"protocol.robust: scenario rg = 0.99: eta = 1.07"),
    ("sets = [{psi_c = 0.9, cells = 64}]", {}, r"protocol.robust.sets\[0\].cells: has no effect"),
    ("sets = [{alpha = 2.0}]", {}, r"protocol.robust.sets\[0\].alpha: has no effect"),
])  # fmt: skip
def test_a_scenario_outside_the_admissible_set_is_named_as_written(write_scene, line, over,
                                                                   match):  # fmt: skip
    """A scenario's parameters are checked as a [parameters] table is, and the error names the
    scenario (it named parameters.mu_s, a key the scene does not have); a key no scenario
    depends on (the layer's cells and alpha) is refused, not ignored."""
    text = SCENE.read_text().replace("rg_range = [0.5, 0.7, 5]", line)
    with pytest.raises(InputError, match=match):
        jamctl.design_protocol(jamctl.load_scene(write_scene(text), over))


def test_saved_protocol_json(design, tmp_path):
    design.save(tmp_path / "o")
    d = json.loads((tmp_path / "o" / "protocol.json").read_text())
    assert {"scenarios", "nominal", "verified", "schedule"} <= set(d)
    assert (tmp_path / "o" / "protocol.png").is_file()


def test_parameter_sets_as_scenarios(write_scene):
    """Scenarios from parameter sets (here another psi_c and the other pressure reading) share
    one schedule with the nominal shape; each verifies with its own tau_cr."""
    text = SCENE.read_text().replace(
        "rg_range = [0.5, 0.7, 5]",
        "rg = [0.6]\nsets = [{psi_c = 0.95}, {normal_stress_coupling = false}]",
    )
    d = jamctl.design_protocol(jamctl.load_scene(write_scene(text), {"protocol.intervals": 8}))
    labels = [s["label"] for s in d["scenarios"]]
    assert labels == ["rg=0.6", "set 0: psi_c=0.95", "set 1: normal_stress_coupling=False"]
    assert d["verified"] and d["solver"]["scenarios"] == 3


def test_robust_start_is_the_nominal_design_only_where_it_serves(design, write_scene):
    """The bundled spread: the nominal design jams part of it, so the robust design starts from a
    constant level. r_g = 0.6 and 0.7: the nominal design serves both and is the start. One
    scenario, the nominal shape: the same problem, so the robust design is the nominal one."""
    assert design.data["solver"]["start"] == "constant"
    for rng, start in (("rg = [0.6, 0.7]", "the nominal design"),
                       ("rg = [0.6]", "the nominal design (the same problem)")):  # fmt: skip
        text = SCENE.read_text().replace("rg_range = [0.5, 0.7, 5]", rng)
        d = jamctl.design_protocol(jamctl.load_scene(write_scene(text), {"protocol.intervals": 12}))
        assert d.data["solver"]["start"] == start and d.verified
        assert d.value >= d.data["nominal"]["value"] * (1 - 1e-9)  # never below the nominal
    assert d.value == d.data["nominal"]["value"]
    np.testing.assert_allclose(d.data["schedule"], d.data["nominal"]["schedule"], atol=0)


def test_robust_collocation_agrees_with_multiple_shooting(write_scene):
    """Both transcriptions of a two-shape robust design converge, verify on every scenario and
    midpoint, and agree to their discretisation error (12 intervals: 9e-5 relative)."""
    text = SCENE.read_text().replace("rg_range = [0.5, 0.7, 5]", "rg_range = [0.5, 0.55, 2]")
    scene = jamctl.load_scene(write_scene(text), {"protocol.intervals": 12})
    col = jamctl.design_protocol(scene, method="collocation")
    ms = jamctl.design_protocol(scene, method="multiple-shooting")
    assert col.data["solver"]["method"] == "collocation" and col.verified and ms.verified
    assert col.value == pytest.approx(ms.value, rel=5e-4)
    np.testing.assert_allclose(col.data["schedule"], ms.data["schedule"], atol=2e-2)


def test_verifications_in_forked_workers_equal_the_serial_runs(design, monkeypatch):
    """The 18 verification runs shared over two forked workers give the records of the same
    runs in this process, bit for bit (one machine)."""
    from jamctl.solvers import sweep
    from jamctl.solvers.protocol import robust
    from jamctl.solvers.protocol.problem import problem_from_scene

    scene = jamctl.load_scene(SCENE, {"protocol.intervals": 12})
    scen, mids = robust.scenarios(scene, scene.protocol["robust"])
    nominal = problem_from_scene(scene)
    pl = list(zip(scen + mids, [robust.scenario_problem(scene, o) for _, o in scen + mids]))
    s = nominal.s
    sched = [([t for t, _ in d["schedule"]], [lv / s for _, lv in d["schedule"]])
             for d in (design.data, design.data["nominal"])]  # fmt: skip
    mset = {lab for lab, _ in mids}
    if sweep.cores() < 2:
        pytest.skip("one core: verify_all runs serially")
    forked = robust.verify_all(pl, nominal, sched, mset)
    monkeypatch.setattr(sweep, "cores", lambda: 1)
    serial = robust.verify_all(pl, nominal, sched, mset)
    assert forked == serial
    assert forked == [design.data["scenarios"], design.data["nominal"]["scenarios"]]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="forked workers: Linux only")
def test_the_verification_workers_end_without_a_traceback():
    """The forked verification workers inherited jamctl's SIGTERM handler: when a pool ended
    (terminate: SIGTERM), an idle worker raised ``Interrupted`` and printed its traceback on
    the user's terminal (about one robust design in six). Their initializer restores the
    default; a worker still starting when the pool ends holds the signal until then
    (:func:`fork_pool`: with the initializer alone, one run of this script in about 60 left a
    worker alive and the pool's exit waiting for it, and another printed tracebacks)."""
    import subprocess
    import sys

    script = (
        "from jamctl import interrupt\n"
        "from jamctl.solvers.protocol.robust import fork_pool\n"
        "interrupt.install()\n"
        "for _ in range(40):\n"
        "    with fork_pool(2) as pool:\n"
        "        pool.map(abs, range(4))\n"
    )
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr[-500:]
