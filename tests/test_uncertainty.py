"""Uncertainty on the jamming boundary (issue 15): linearised (exact gradients) and sampled
bands agree for small covariances; inputs from a TOML table or a calibration.json."""

import json
import subprocess
import sys

import numpy as np
import pytest

from jamctl.errors import InputError
from jamctl.solvers import uncertainty as U


def test_sampled_and_linearised_bands_agree_for_small_covariances():
    unc = U.Uncertainty(("psi_c", "eta_c"), np.array([0.85, 0.746]),
                        np.diag([0.02**2, 0.01**2]), "test")  # fmt: skip
    b = U.boundary_band([0.3, 0.6], U.base_vector(0.0, 0.38, True), unc, samples=300, seed=2)
    assert not b["failed_samples"] and b["samples"] == 300
    # sd of a 300-sample sd: ~4 %; the linearisation's own error is far below that here
    np.testing.assert_allclose(b["sample_sd"], b["linear_sd"], rtol=0.12)
    np.testing.assert_allclose(b["sample_mean"], b["nominal"], atol=0.3 * b["linear_sd"].max())


def test_phase_diagram_with_an_uncertainty_file(tmp_path):
    f = tmp_path / "u.toml"
    f.write_text("[uncertainty]\npsi_c = [0.85, 0.02]\neta_c = [0.746, 0.01]\n")
    out = tmp_path / "pd"
    r = subprocess.run(
        [sys.executable, "-m", "jamctl.cli", "phase-diagram", "--points", "6", "--level-points",
         "3", "--gamma0-points", "1", "--uncertainty", str(f), "--samples", "40", "--out",
         str(out), "--quiet"], capture_output=True, text=True,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert (out / "phase_uncertainty.png").is_file()
    rows = (out / "phase_uncertainty.csv").read_text().splitlines()
    assert rows[0].startswith("rg,tau_cr_max_ratio,linear_sd") and len(rows) == 7
    summ = json.loads((out / "phase_diagram.json").read_text())["uncertainty"]
    assert summ["samples"] == 40 and summ["parameters"] == {"psi_c": 0.85, "eta_c": 0.746}


def test_calibration_json_as_input(tmp_path):
    good = {"parameters": {"psi_c": {"value": 0.9, "stderr": 0.01},
                           "eta_c": {"value": 0.7, "stderr": 0.02}},
            "correlation": [[1.0, 0.5], [0.5, 1.0]]}  # fmt: skip
    (tmp_path / "c.json").write_text(json.dumps(good))
    u = U.load(tmp_path / "c.json")
    np.testing.assert_allclose(u.cov, [[1e-4, 1e-4], [1e-4, 4e-4]])
    bad = {"parameters": {"mu_s": {"value": 0.4, "stderr": None}}, "correlation": None}
    (tmp_path / "b.json").write_text(json.dumps(bad))
    with pytest.raises(InputError, match="no covariance"):
        U.load(tmp_path / "b.json")
    (tmp_path / "x.toml").write_text("[uncertainty]\nbeta = [1.0, 0.1]\n")
    with pytest.raises(InputError, match="beta: allowed parameters: mu_s"):
        U.load(tmp_path / "x.toml")


def test_a_calibration_result_object_is_its_calibration_json(tmp_path):
    """From Python the fit itself is accepted where its calibration.json is: the same means,
    covariance and model; anything else is refused in one short line."""
    from jamctl.results.jobs import CalibrationResult

    doc = {"parameters": {"psi_c": {"value": 0.9, "stderr": 0.01},
                          "eta_c": {"value": 0.7, "stderr": 0.02}},
           "correlation": [[1.0, -0.3], [-0.3, 1.0]],
           "provenance": {"model": {"mu_s": 0.4, "normal_stress_coupling": False,
                                    "eq5_constants": {"lambda_k": 5.5}}}}  # fmt: skip
    (tmp_path / "c.json").write_text(json.dumps(doc))
    a, b = U.load(CalibrationResult("calibrate", doc, {})), U.load(tmp_path / "c.json")
    assert a.names == b.names and a.model == b.model == doc["provenance"]["model"]
    np.testing.assert_array_equal(a.mean, b.mean)
    np.testing.assert_array_equal(a.cov, b.cov)
    msg = r"^phase_diagram: uncertainty: \[0, 0, .{0,30}\.\.\. is not allowed; allowed: "
    with pytest.raises(InputError, match=msg + ".* or a CalibrationResult$"):
        U.load([0] * 1000)


def test_a_spread_of_zero_or_a_foreign_table_is_refused_and_a_failed_draw_is_reported(
    tmp_path, monkeypatch
):
    """sd = 0 (once a NaN band and an internal error), a table beside [uncertainty] (once
    ignored); a draw CVODES cannot integrate (a huge psi: CV_TOO_MUCH_WORK, once an internal
    error) is a failed sample, reported."""
    (tmp_path / "z.toml").write_text("[uncertainty]\npsi_c = [0.85, 0.0]\n")
    with pytest.raises(InputError, match=r"psi_c\[1\]: 0.0 is out of range; allowed: a finite "):
        U.load(tmp_path / "z.toml")
    (tmp_path / "e.toml").write_text("[uncertainty]\npsi_c = [0.85, 0.02]\n[draws]\nn = 5\n")
    with pytest.raises(InputError, match="draws: unknown key; allowed: uncertainty"):
        U.load(tmp_path / "e.toml")
    from jamctl import buffers

    real = buffers.call

    def stalls(fn, *a, **k):
        if "stacked" in fn.name():
            raise RuntimeError('CVode returned "CV_TOO_MUCH_WORK"')
        return real(fn, *a, **k)

    monkeypatch.setattr(buffers, "call", stalls)
    out = U.sample_chunk([([0.3, 0.6], U.base_vector(0.0, 0.38, True), ("psi_c",), [0.9])])
    assert out[0].startswith("failed: strain path: cvodes could not integrate the grid")


@pytest.mark.parametrize(
    "samples, diff, says",
    [
        (200, 0.05, False),
        (200, 0.37, True),
        (40, 0.30, False),
        (40, 0.42, True),
        (200, None, False),
    ],
)
def test_the_summary_says_when_the_linearised_band_does_not_describe_the_spread(
    samples, diff, says
):
    """The linearised band assumes a small, untruncated spread; where the sampled sd differs by
    more than 20 % and 3 standard errors of a sampled sd (0.21 at 200 draws, 0.34 at 40), the
    summary line says so (a 26 %-truncated spread differed by 37 %)."""
    from jamctl.cli import uncertainty_line

    unc = {"samples": samples, "truncated_mass": 0.257, "failed_samples": [],
           "max_rel_diff_sd_sampled_vs_linear": diff}  # fmt: skip
    line = uncertainty_line(unc)
    assert line.startswith(f"uncertainty: {samples} draws, 25.7% of the mass outside")
    assert ("read the sampled band" in line) == says
    if says:
        assert f"by up to {diff:.0%}" in line


def test_a_spread_away_from_the_defaults_draws_boundary_and_band_from_its_means():
    """An [uncertainty] table's means are the parameters' values: the boundary was drawn with
    the printed constants (eta_c 0.746: peak 1.24) while the band sat around the means (eta_c
    1e-8: 1.0000), two models in one output. A value given beside it must equal the mean."""
    import jamctl

    grid = {"points": 3, "level_points": 2, "gamma0_points": 1, "samples": 10}
    pd = jamctl.phase_diagram(uncertainty={"psi_c": [0.7, 0.02]}, **grid)
    # the band's nominal column by the batch solver, the boundary by continuation: both at the
    # strain solves' tolerance (1e-12), so equal far inside 1e-9 (2.4e-2 apart before)
    np.testing.assert_allclose(pd.band["tau_cr_max_ratio"], pd.tau_cr_max_ratio, rtol=1e-9)
    assert pd.data["provenance"]["model"]["eq5_constants"]["psi_c"] == 0.7
    same = jamctl.phase_diagram(psi_c=0.7, **{k: v for k, v in grid.items() if k != "samples"})
    assert same.tau_cr_max_ratio.tolist() == pd.tau_cr_max_ratio.tolist()
    with pytest.raises(InputError, match=r"^phase_diagram: psi_c: 0.8 contradicts the "
                       r"uncertainty's mean 0.7 \(uncertainty \(a mapping\)\)"):  # fmt: skip
        jamctl.phase_diagram(uncertainty={"psi_c": [0.7, 0.02]}, psi_c=0.8, **grid)
