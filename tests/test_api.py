"""The public API: the README example, result objects and the save/load round trip (the
committed reference outputs are checked in tests/test_references.py)."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from matplotlib.figure import Figure

import jamctl
from jamctl.io.scene import PRESETS

ROOT = Path(__file__).resolve().parents[1]
PROBLEMS = ROOT / "problems"


def test_api_example(tmp_path):
    scene = jamctl.load_scene(PROBLEMS / "fig4_double_reversal.toml", rg=0.5, accuracy="fast")
    assert scene.parameters["rg"] == 0.5 and scene.solver["reltol"] == PRESETS["fast"]["reltol"]
    result = jamctl.simulate(scene)
    assert isinstance(result, jamctl.SimulationResult)
    assert "uniform" in result.model_reason and result.model == "homogeneous"
    case = result["1.1"]
    assert isinstance(case, jamctl.CaseResult) and result[0] is case
    assert case.jammed and case.t_jam > 0 and 0 < case.gamma_jam <= case.gamma_cr
    assert case.t_hat.shape == case.gamma.shape == case.shear_rate.shape
    assert case.A.shape == (len(case.t_hat), 3, 3)
    assert np.allclose(np.trace(case.A, axis1=1, axis2=2), 1.0, atol=1e-9)
    assert np.allclose(case.A[:, 0, 0] + case.A[:, 1, 1], case.A_p, atol=1e-12)
    assert isinstance(result.plot(), Figure)
    with pytest.raises(KeyError, match="1.1, 1.13"):
        result["9"]
    # a level finds its case; a bad key or position is a JamctlError that indexing's callers
    # catch as KeyError / IndexError (they were bare KeyError and IndexError)
    assert result[1.1] is case and result[np.float64(1.13)] is result[-1] is result[1]
    for bad, err in (("9", KeyError), (99, IndexError), (slice(0, 1), KeyError), (2.5, KeyError)):
        with pytest.raises(jamctl.NotFoundError) as e:
            result[bad]
        assert isinstance(e.value, err) and isinstance(e.value, jamctl.JamctlError)
        assert "allowed: a label (1.1, 1.13), a level or a position" in str(e.value)
    crit = jamctl.critical_shear(rg=0.6, levels=(1.1, 1.13), normal_stress_coupling=False)
    assert isinstance(crit, jamctl.CriticalShear)
    # the curve passes through the reported maximum and the level crossings (second method:
    # the curve is a forward integration, the extrema and crossings Newton solves)
    g = [crit.gamma_at_max, crit.gamma_cr[1.1], crit.gamma_cr[1.13]]
    assert np.allclose(crit.curve(g), [crit.tau_cr_max_ratio, 1.1, 1.13], rtol=1e-9)
    assert isinstance(crit.plot(), Figure)
    assert crit.to_dict()["gamma_cr"]["1.1"] == crit.gamma_cr[1.1]


def test_save_load_round_trip(tmp_path):
    res = jamctl.simulate(
        jamctl.load_scene(PROBLEMS / "fig4_double_reversal.toml", accuracy="fast")
    )
    res.save(tmp_path / "r")
    back = jamctl.load_result(tmp_path / "r")
    assert back.labels == res.labels and back.to_dict() == res.to_dict()
    for a, b in zip(res, back):
        for k in ("t_hat", "level", "gamma", "shear_rate", "A_p", "tau_cr_ratio", "A"):
            assert np.array_equal(getattr(a, k), getattr(b, k)), k
    assert (tmp_path / "r" / "rate_strain.png").stat().st_size > 1000


def test_layered_fields_and_xarray(tmp_path):
    scene = jamctl.load_scene(PROBLEMS / "layered_disordered_band.toml", cells=8, accuracy="fast")
    res = jamctl.simulate(scene)
    case = res[0]
    assert res.model == "layered" and case.layered
    ds = case.to_xarray()
    assert ds["shear_rate"].dims == ("t_hat", "y") and ds.sizes["y"] == 8
    # the overall rate is the mean of the local rates (MODEL.md)
    assert np.allclose(case.field_shear_rate.mean(axis=1), case.shear_rate, rtol=1e-12)
    res.save(tmp_path / "b")
    back = jamctl.load_result(tmp_path / "b")
    assert np.array_equal(back[0].field_A_p, case.field_A_p)
    assert np.array_equal(back[0].y, case.y)
    assert (tmp_path / "b" / f"fields_{case.label}.nc").is_file()
    assert isinstance(case.plot_fields(), Figure)


def test_bundled_scenes_are_the_problems_folder():
    """The wheel ships ``problems/`` as ``jamctl/scenes`` (one set of files, no copies)."""
    from jamctl.io.scene import BUNDLED, bundled_scenes

    assert BUNDLED.resolve() == PROBLEMS.resolve()
    assert set(bundled_scenes()) == {p.stem for p in PROBLEMS.glob("*.toml")}
    assert all(desc for _, desc in bundled_scenes().values())


def test_lint_and_format_clean():
    for cmd in (["check", "jamctl", "tests"], ["format", "--check", "jamctl", "tests"]):
        r = subprocess.run(
            [sys.executable, "-m", "ruff", *cmd], cwd=ROOT, capture_output=True, text=True
        )
        assert r.returncode == 0, r.stdout + r.stderr


def test_settings_are_typed_documented_and_frozen():
    import dataclasses

    from jamctl.io.settings import InitialState, Parameters, ProtocolSettings, SolverSettings

    scene = jamctl.load_scene(PROBLEMS / "fig4_double_reversal.toml", rg=0.5)
    P = scene.parameters
    assert isinstance(P, Parameters) and P.rg == P["rg"] == 0.5 and dict(P)["mu_s"] == 0.38
    with pytest.raises(dataclasses.FrozenInstanceError):
        P.rg = 0.7
    for cls in (Parameters, SolverSettings, InitialState, ProtocolSettings):
        docs = cls.docs()
        assert set(docs) == set(cls.defaults()) and all(len(d) > 8 for d in docs.values())


def test_phase_diagram_and_protocol_are_typed_results(tmp_path):
    pd = jamctl.phase_diagram(rg_min=0.3, rg_max=0.8, points=6, level_points=4, gamma0_points=2)
    assert isinstance(pd, jamctl.PhaseDiagram)
    assert pd.rg.shape == pd.tau_cr_max_ratio.shape == (6,)
    assert pd.gamma_cr.shape == (4, 6) and len(pd.levels) == 4
    # the map is consistent with its boundary: jammed (finite gamma_cr) exactly below it
    below = pd.levels[:, None] < pd.tau_cr_max_ratio[None, :]
    assert np.array_equal(np.isfinite(pd.gamma_cr), below)
    assert isinstance(pd.plot(), Figure) and isinstance(pd.plot("preshear_threshold.png"), Figure)
    design = jamctl.design_protocol(PROBLEMS / "protocol_unjam.toml")
    assert isinstance(design, jamctl.ProtocolDesign) and design.verified
    assert design.schedule.shape == (41, 2) and len(design.response["t_hat"]) > 41
    assert isinstance(design.plot(), Figure)
    design.save(tmp_path / "p")
    assert (tmp_path / "p" / "protocol.json").is_file()


def test_readme_python_example_runs(tmp_path, monkeypatch):
    """The README's Python example runs as written, through the public API only."""
    import shutil

    text = (ROOT / "README.md").read_text()
    start = text.index("```python\n", text.index("## Using jamctl from Python")) + len(
        "```python\n"
    )
    code = text[start : text.index("```", start)]
    assert "from jamctl." not in code
    shutil.copytree(PROBLEMS, tmp_path / "problems")
    monkeypatch.chdir(tmp_path)
    exec(compile(code, "README.md", "exec"), {})
    assert (tmp_path / "out" / "fig4_rg05" / "summary.json").is_file()
    assert (tmp_path / "out" / "export" / "manifest.json").is_file()


def test_typed_export_result():
    """export returns an ExportResult: names, parameter orders, and each function loadable, equal
    to the in-process model."""
    from jamctl.model import strain

    res = jamctl.export(PROBLEMS / "fig4_double_reversal.toml")
    assert isinstance(res, jamctl.ExportResult) and "tau_cr" in res.functions
    shape = list(res.parameter_order["shape_values"].values())
    a = np.array([0.7, 0.12, 0.11])
    A = np.array([[0.7, 0.11, 0], [0.11, 0.12, 0], [0, 0, 0.18]])
    val = float(res.function("tau_cr")(A, 1.0, 1000.0, [0.6, 0.38, 1.0, *shape]))
    assert val == pytest.approx(strain.critical_shear(a, 1.0, 0.6, 0.38, True) * 1000, rel=1e-14)
    with pytest.raises(KeyError, match="not exported"):
        res.function("nope")


def test_result_objects_are_uniform(tmp_path):
    fit = jamctl.calibrate("letter_fit")
    assert isinstance(fit, jamctl.CalibrationResult) and isinstance(fit, jamctl.JobResult)
    assert set(fit.values) == set(fit.parameters) == {"lambda_k", "psi_c", "eta_c"}
    assert fit.correlation.shape == (3, 3) and fit.status == "ok"
    assert fit.fitted_scene().kind == "critical" and isinstance(fit.plot(), Figure)
    c = jamctl.critical_shear(0.6, 1.1)  # a scalar level
    c.save(tmp_path / "c")
    assert json.loads((tmp_path / "c" / "critical.json").read_text())["rg"] == 0.6
    unc = tmp_path / "u.toml"
    unc.write_text("[uncertainty]\npsi_c = [0.85, 0.02]\n")
    pd = jamctl.phase_diagram(rg_min=0.4, rg_max=0.8, points=4, level_points=2, gamma0_points=1,
                              uncertainty=unc, samples=12)  # fmt: skip
    assert pd.band["sample_sd"].shape == (4,) and np.all(pd.band["linear_sd"] > 0)
    assert jamctl.phase_diagram(points=3, level_points=2, gamma0_points=1).band is None
    assert not {"annotations", "teardown"} & set(dir(jamctl))


def test_protocol_design_reports_ipopt_iterations_and_draws_bars():
    """A design's IPOPT iterations count up through on_progress (their total sent at the end,
    equal to the iterations the result reports), and show_progress draws them as a tqdm bar."""
    import io

    seen, buf = [], io.StringIO()
    jamctl.on_progress(lambda label, done, total: seen.append((label, done, total)))
    jamctl.show_progress(file=buf)
    try:
        res = jamctl.design_protocol("protocol_least_work")
    finally:
        jamctl.show_progress(False)
        jamctl.on_progress(None)
    ipopt = [(d, t) for lab, d, t in seen if lab == "IPOPT"]
    n = res["solver"]["iterations"]
    assert [d for d, _ in ipopt] == list(range(n + 1)) + [n]
    assert all(t is None for _, t in ipopt[:-1]) and ipopt[-1][1] == n
    assert "IPOPT: 100%" in buf.getvalue() and f"{n}/{n}" in buf.getvalue()


def test_progress_callback_reports_long_work():
    seen = []
    jamctl.on_progress(lambda label, done, total: seen.append((label, done, total)))
    try:
        jamctl.phase_diagram(points=4, level_points=2, gamma0_points=2)
    finally:
        jamctl.on_progress(None)
    assert seen and all(0 < d <= t for _, d, t in seen)
    assert {lab for lab, _, _ in seen} >= {"pre-shear"}
    assert any(d == t for _, d, t in seen)  # every sweep reports its end
    with pytest.raises(jamctl.InputError, match="not callable"):
        jamctl.on_progress(42)


def test_numpy_scalars_no_levels_and_what_is_not_a_scene():
    """NumPy integers are numbers (np.int64(0) was refused while 0 was taken), ``levels=None``
    means none (a TypeError), a scene that is not a path or name is one InputError (a
    TypeError), and a curve to a strain CVODES cannot reach is a SolverError (a RuntimeError
    of CasADi's)."""
    from jamctl.errors import InputError, SolverError

    a, b = jamctl.critical_shear(np.int64(0), levels=None), jamctl.critical_shear(0, levels=())
    assert a.record == b.record and a.gamma_cr == {}
    assert type(jamctl.critical_shear(np.float32(0.5), levels=np.int64(2)).rg) is float
    with pytest.raises(InputError, match="True_ is not a finite number"):
        jamctl.critical_shear(np.bool_(True))
    for bad in (3, None, ""):
        for fn in (jamctl.load_scene, jamctl.simulate):
            with pytest.raises(InputError, match="allowed: a Scene, the path of a scene file"):
                fn(bad)
    with pytest.raises(SolverError, match=r"could not integrate to gamma = 1e\+07"):
        jamctl.critical_shear(0.6).curves(1e7, 10)
    for bad in ("nothing", -1.0):  # a string was a NumPy DTypePromotionError
        with pytest.raises(InputError, match="gamma_end: "):
            jamctl.critical_shear(0.6).plot(bad)


def test_values_from_numpy_and_nested_overrides_are_those_of_a_scene_file(tmp_path):
    """From Python, tuples, NumPy arrays and NumPy scalars are values as TOML gives them (a
    levels array was refused, a NumPy integer count reached the JSON writer as a TypeError),
    and a nested mapping is its dotted keys."""
    assert [c.label for c in jamctl.load_scene("fig5_no_jam", {"loading.levels": np.array(
        [1.2, 1.3])}).cases] == ["1.2", "1.3"]  # fmt: skip
    ranges = [(0.5, 0.6), np.array([0.5, 0.6]), [np.float64(0.5), 0.6]]
    scenes = [jamctl.load_scene("control_mismatch", {"plant.spread.rg": r}) for r in ranges]
    nested = jamctl.load_scene("control_mismatch", {"plant": {"spread": {"rg": [0.5, 0.6]},
                                                              "noise": 0.02}})  # fmt: skip
    for sc in [*scenes, nested]:  # the plant table as the file would give it
        assert sc.plant["spread"]["rg"] == [0.5, 0.6] and type(sc.plant["spread"]["rg"][0]) is float
    assert nested.plant["noise"] == 0.02  # (as lists, the control settings take them)
    pd = jamctl.phase_diagram(points=np.int64(3), level_points=np.int32(2),
                              gamma0_points=np.int64(1), level_max=np.float32(1.25))  # fmt: skip
    again = jamctl.phase_diagram(points=3, level_points=2, gamma0_points=1,
                                 level_max=float(np.float32(1.25)))  # fmt: skip
    assert pd.rg.tolist() == again.rg.tolist() and pd.data == again.data
    assert pd.save(tmp_path / "pd").is_dir()
    coupled = jamctl.critical_shear(0.6, normal_stress_coupling=np.bool_(False))
    assert coupled.record == jamctl.critical_shear(0.6, normal_stress_coupling=False).record


def test_api_arguments_of_the_wrong_kind_are_input_errors(tmp_path):
    """rg=None or a set (an internal TypeError once), a keyword override named as a keyword
    (not as the CLI's --set), an uncertainty path that is a directory named as such."""
    for rg in (None, {0.6}):
        with pytest.raises(jamctl.InputError, match="^rg: "):
            jamctl.critical_shear(rg)
    assert len(jamctl.critical_shear(range(0, 1))) == 1  # any sequence is a list of shapes
    with pytest.raises(jamctl.InputError, match=r"keyword colour: unknown key"):
        jamctl.load_scene("fig5_no_jam", colour=1)
    with pytest.raises(jamctl.InputError, match="file: not a regular file"):
        jamctl.phase_diagram(points=3, uncertainty=tmp_path)
    # each once an internal AttributeError / TypeError, or a format named by its first letter
    with pytest.raises(jamctl.InputError, match="^load_scene: overrides: list is not allowed"):
        jamctl.load_scene("fig4_double_reversal", [("rg", 0.5)])
    with pytest.raises(jamctl.InputError, match="^phase_diagram: uncertainty: 5 is not allowed"):
        jamctl.phase_diagram(points=3, uncertainty=5)
    with pytest.raises(jamctl.InputError, match=r"^phase_diagram: uncertainty.psi_c: allowed"):
        jamctl.phase_diagram(points=3, uncertainty={"psi_c": 0.85})
    with pytest.raises(jamctl.InputError, match="^show_progress: on: 'yes' is not allowed"):
        jamctl.show_progress("yes")
    with pytest.raises(jamctl.errors.NotFoundError, match="no table 'calibration.json'"):
        jamctl.calibrate("letter_fit", figure=False).table("calibration.json")  # once parsed
    assert set(jamctl.export("fig5_no_jam", formats="casadi").files) == set(
        jamctl.export("fig5_no_jam", formats=["casadi"]).files
    )


def test_uncertainty_from_python_is_the_table_of_the_file(tmp_path):
    """``phase_diagram(uncertainty={name: [mean, sd]})`` draws the band a TOML file with that
    ``[uncertainty]`` table draws (the same seed: the same band)."""
    f = tmp_path / "u.toml"
    f.write_text("[uncertainty]\npsi_c = [0.85, 0.02]\n")
    kw = {"points": 3, "level_points": 2, "gamma0_points": 1, "samples": 10}
    a = jamctl.phase_diagram(uncertainty={"psi_c": [0.85, 0.02]}, **kw).band
    b = jamctl.phase_diagram(uncertainty=f, **kw).band
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])


@pytest.mark.parametrize("call, says", [
    (lambda: jamctl.phase_diagram(samples="x"), "samples: 'x' is not an integer"),
    (lambda: jamctl.phase_diagram(seed=None), "seed: None is not an integer"),
    (lambda: jamctl.phase_diagram(level_max=10**400),
     "level_max: an integer of 401 digits is not allowed; allowed: a finite number > 1"),
    (lambda: jamctl.simulate("fig5_no_jam", orientation="x"),
     "orientation: 'x' is not allowed; allowed: auto, planar, full"),
    (lambda: jamctl.simulate("fig5_no_jam", progress="x"),
     "simulate: progress: 'x' is not allowed; allowed: a function progress(label, t_hat)"),
    (lambda: jamctl.export("fig5_no_jam", model=float("nan")),
     "model: nan is not allowed; allowed: auto, homogeneous, layered"),
    (lambda: jamctl.calibrate("letter_fit", data=-1),
     "calibrate: data: allowed: a list of mappings"),
    (lambda: jamctl.load_result(None), "load_result: path: None is not allowed"),
    (lambda: jamctl.critical_shear(0.5).curve("x"),
     "curve: gamma: allowed: a strain or a list of strains, finite, >= 0"),
    (lambda: jamctl.phase_diagram(points=10**30),  # bounded on the CLI only: NumPy's error
     "phase_diagram: work bound: solves (points x level-points + points x gamma0-points) = "
     "4.8e+31 (at most 1e+05); change points, level_points or gamma0_points, or pass --force"),
])  # fmt: skip
def test_keywords_of_the_wrong_kind_are_input_errors(call, says):
    """A keyword's value of the wrong kind was a KeyError, TypeError, ValueError or NumPy's
    UFuncTypeError from inside (samples and seed were checked only with an uncertainty; an
    orientation or model not among the choices reached a lookup or the JSON writer)."""
    with pytest.raises(jamctl.InputError) as err:
        call()
    assert str(err.value).startswith(says) or f": {says}" in str(err.value), err.value


def test_a_huge_integer_where_a_number_is_allowed_is_a_float():
    """10**30 as level_max stayed a Python int, and NumPy's grid of it an array of objects."""
    from jamctl.io import validate as v

    assert v.number("level_max", 10**30, v.POSITIVE) == 1e30
    assert isinstance(v.number("level_max", 10**30, v.POSITIVE), float)
    assert isinstance(v.number("points", 3, v.Range(2, None, integer=True)), int)


def test_missing_levels_and_entries_are_not_found_errors():
    """gamma_cr[a level not computed] and job_result["no such key"] were bare KeyErrors."""
    cs = jamctl.critical_shear(0.6, levels=[1.1])
    with pytest.raises(jamctl.NotFoundError, match=r"no such level \(computed: 1.1\)"):
        cs.gamma_cr[1.2]
    with pytest.raises(KeyError):  # still a KeyError, as a mapping's lookup is
        cs.gamma_cr[1.2]
    assert cs.gamma_cr == {1.1: cs.gamma_cr[1.1]} and cs.gamma_cr.get(1.2) is None
    ex = jamctl.export("fig4_double_reversal")
    with pytest.raises(jamctl.NotFoundError, match="'nope': no such entry; allowed: "):
        ex["nope"]
