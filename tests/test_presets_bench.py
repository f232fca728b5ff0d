"""Accuracy presets set tolerances and grids together; the benchmarks compute what they claim."""

import pytest
from conftest import PROBLEMS

from jamctl.bench.critical import bench_critical
from jamctl.io.scene import PRESETS, load_scene
from jamctl.jobs.simulate import simulate_scene


def test_presets_set_keys_and_explicit_keys_win():
    sc = load_scene(PROBLEMS / "fig4_double_reversal.toml", [("accuracy", "fast")])
    assert sc.solver["reltol"] == PRESETS["fast"]["reltol"]
    assert sc.parameters["cells"] == PRESETS["fast"]["cells"]
    sc = load_scene(
        PROBLEMS / "fig4_double_reversal.toml", [("accuracy", "precise"), ("reltol", 1e-7)]
    )
    assert sc.solver["reltol"] == 1e-7 and sc.solver["abstol"] == PRESETS["precise"]["abstol"]
    with pytest.raises(Exception, match="solver.accuracy"):
        load_scene(PROBLEMS / "fig4_double_reversal.toml", [("accuracy", "sloppy")])


def test_presets_order_the_error():
    """fast > default > precise in the error of t_jam against a tight reference."""

    def t_jam(over):
        sc = load_scene(PROBLEMS / "fig4_double_reversal.toml", over)
        sc.cases = sc.cases[:1]
        return simulate_scene(sc, quiet=True)[1][0][4]["t_jam"]

    ref = t_jam([("reltol", 1e-12), ("abstol", 1e-14), ("output_dt", 1.0)])
    err = {p: abs(t_jam([("accuracy", p)]) - ref) for p in PRESETS}
    assert err["fast"] > err["default"] > err["precise"]
    assert err["precise"] < 1e-5 * ref


def test_critical_benchmark_reports_errors_and_times():
    res = bench_critical(shapes=4, repeats=1, quiet=True)
    assert res["median_s"]["jamctl"] > 0 and res["median_s"]["scipy"] > 0
    for who in ("jamctl", "scipy"):
        e = res["error_vs_reference"][who]
        assert all(v["mismatches"] == 0 for v in e.values())
    assert res["error_vs_reference"]["jamctl"]["tau_cr_max_ratio"]["max_rel_error"] < 1e-10
    assert res["reference_vs_scipy_1e-13"]["tau_cr_max_ratio"]["max_rel_error"] < 1e-11


def test_pair_ratio_quartiles_are_those_of_the_per_pair_ratios():
    """The time-to-answer bench's per-pair ratios: quartiles (inclusive) of num_i / den_i, so a
    pair measured during a slow spell of the machine counts as one pair, not twice."""
    from jamctl.bench.startup import _pair_ratios

    assert _pair_ratios([2.0, 8.0, 6.0, 4.0], [1.0, 1.0, 1.0, 1.0]) == [3.5, 5.0, 6.5]
    # both sides slowed by the same factor in one pair: its ratio is unchanged
    assert _pair_ratios([1.0, 3.0, 1.0], [0.5, 1.5, 0.5]) == [2.0, 2.0, 2.0]
    assert _pair_ratios([0.3], [0.1]) == pytest.approx([3.0] * 3)


@pytest.mark.slow
def test_time_to_answer_bench_times_equal_or_better_accuracy(tmp_path):
    """Whole-process pairs: each layered peer is timed at a tolerance at least as accurate as
    jamctl's run (the bench picks the loosest such DOP853 tolerance), every time is positive."""
    from jamctl.bench import startup

    res = startup.run(tmp_path, repeats=1, shapes=3)
    assert res["critical_startup"]["ratio_jamctl_over_import"] > 0
    assert res["critical_batch"]["max_rel_diff_tau_cr_max"] < 1e-8
    for key in ("band_256", "fig4_case"):
        for rt in ("1e-7", "1e-8", "1e-10"):
            e = res[key][f"jamctl_reltol_{rt}"]
            assert e["scipy_dop853_s"] > 0 and e["jamctl_api_s"] > 0
            q1, q2, q3 = e["ratio_pair_quartiles"]
            assert 0 < q1 <= q2 <= q3
            peer_ok = e["error_scipy"] <= e["error_jamctl"]
            assert peer_ok or e["scipy_dop853_rtol"] == startup.PEER_RTOLS[-1], (key, rt, e)
        cold = res[key]["jamctl_reltol_1e-8_cold_cache"]  # a first run, empty disk cache
        assert cold["jamctl_api_s"] > 0 and cold["ratio_pair_quartiles"][0] > 0


def test_the_letter_readings_stay_admissible_at_every_plotted_shape():
    """``jamctl bench letter`` evaluates each reading, fitted at r_g = 0.6, at r_g up to 0.9;
    with eta_c bounded by 0.76 the 3-constant fit with the coupling ended on that bound, where
    eta > 1 at r_g = 0.9, and the whole bench stopped on the admissibility error."""
    import numpy as np

    from jamctl.bench import letter
    from jamctl.model import admissible
    from jamctl.model import equations as model

    hi = letter.BOUNDS["eta_c"][1]
    shape = lambda eta_c: model.shape_vector({"eta_c": eta_c})  # noqa: E731
    assert all(admissible.violation(rg, shape(hi)) is None for rg in letter.PLOTTED)
    assert admissible.violation(max(letter.PLOTTED), shape(hi * 1.001)) is not None
    fit = letter.fit_reading(True, "letter", ("lambda_k", "psi_c", "eta_c"))
    assert fit["status"].startswith("converged")
    ev = letter.evaluate(np.array(fit["q"]), True)  # raised InputError (eta = 1.00016)
    assert ev["argmax_rg"] in letter.PLOTTED
