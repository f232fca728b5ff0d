"""Figures are titled by the parameters run (never by a scene's description), in mathtext,
without code identifiers, and jamctl's house style never changes the user's rcParams."""

from __future__ import annotations

import matplotlib
import numpy as np
import pytest

import jamctl
from jamctl.io import plots

CODE_WORDS = ("normal_stress_coupling", "rate_magnitude", "_", "tau_cr^")


def _texts(fig) -> list[str]:
    out = [fig._suptitle.get_text()] if fig._suptitle is not None else []
    for ax in fig.axes:
        out += [ax.get_title(), ax.get_xlabel(), ax.get_ylabel()]
        out += [t.get_text() for t in ax.get_xticklabels() + ax.get_yticklabels()]
        leg = ax.get_legend()
        if leg is not None:
            out += [t.get_text() for t in leg.get_texts()]
    return [t for t in out if t]


def _no_code(texts):
    import re

    for t in texts:
        plain = re.sub(r"\$[^$]*\$", " ", t)  # mathtext is notation, not code
        words = [w for w in plain.split() if "_" in w and not w.startswith("\\")]
        assert not [w for w in words if w.strip(",;()").isidentifier()], t


def test_simulation_plot_is_titled_by_the_parameters_run():
    before = dict(matplotlib.rcParams)
    res = jamctl.simulate(jamctl.load_scene("fig4_double_reversal", rg=0.5, accuracy="fast",
                                            psi_c=0.8))  # fmt: skip
    fig = res.plot()
    title = fig.axes[0].get_title()
    assert "$r_g$ = 0.5" in title and r"$\psi_c$ = 0.8" in title and "0.6" not in title
    assert "Letter Fig. 4" not in title  # the scene's description says r_g = 0.6
    _no_code(_texts(fig))
    assert dict(matplotlib.rcParams) == before  # the house style is local to jamctl's figures


def test_strain_space_and_phase_figures_name_the_pressure_reading(tmp_path):
    assert plots.parameter_title({"rg": 0.6, "normal_stress_coupling": False}) == (
        r"$r_g$ = 0.6, $p = \sigma_n$"
    )
    pd = jamctl.phase_diagram(rg_min=0.3, rg_max=0.8, points=4, level_points=3, gamma0_points=1,
                              psi_c=0.7, normal_stress_coupling=False)  # fmt: skip
    for fig in (pd.plot(), pd.plot("preshear_threshold.png")):
        title = fig.axes[0].get_title()
        assert r"$\psi_c$ = 0.7" in title and r"$p = \sigma_n$" in title, title
        _no_code(_texts(fig))


def test_critical_shear_and_letter_figures_are_titled_by_the_parameters_run(monkeypatch):
    """A shape's tau_cr curve (``CriticalShear.plot``) and the Figs. 2/3 job: r_g, the
    constants and the pressure reading run (here another psi_c), not the scene's."""
    fig = jamctl.critical_shear(0.5, levels=1.1, psi_c=0.8).plot()
    title = fig.axes[0].get_title()
    assert "$r_g$ = 0.5" in title and r"$\psi_c$ = 0.8" in title and r"$\sigma_{yy}" in title
    _no_code(_texts(fig))
    saved = {}
    monkeypatch.setattr(plots, "save", lambda fig, path: saved.setdefault(path.name, fig))
    jamctl.run_scene(jamctl.load_scene("fig2_fig3_critical_shear", psi_c=0.8))
    for name, what in (("fig2_tau_cr.png", r"$\tau_{cr}/\tau_{cr}^s$"), ("fig3_A_p.png", "$A_p")):
        top = saved[name]._suptitle.get_text()
        assert what in top and r"$\psi_c$ = 0.8" in top, (name, top)
        _no_code(_texts(saved[name]))


def test_uncertainty_band_names_the_spread_and_the_model(monkeypatch, tmp_path):
    """phase_uncertainty.png: the uncertain constants, the draws and the pressure reading run;
    a second panel shows the band's deviation (visible at any sd)."""
    f = tmp_path / "u.toml"
    f.write_text("[uncertainty]\npsi_c = [0.85, 0.02]\n")
    saved = {}
    monkeypatch.setattr(plots, "save", lambda fig, path: saved.setdefault(path.name, fig))
    jamctl.phase_diagram(points=4, level_points=3, gamma0_points=1, uncertainty=f, samples=20,
                         normal_stress_coupling=False)  # fmt: skip
    fig = saved["phase_uncertainty.png"]
    title = fig.axes[0].get_title()
    assert r"$\psi_c$" in title and "20 draws" in title and r"$p = \sigma_n$" in title, title
    assert fig.axes[1].get_ylabel() == "deviation from the mean"
    _no_code(_texts(fig))


def test_robust_design_figure_sorts_the_scenarios_and_draws_the_required_margin(monkeypatch):
    """The robust design's figure: the nominal shape and the constants run, the scenarios'
    r_g range, the verified scenarios sorted by r_g (midpoints starred) and the margin line."""
    saved = {}
    monkeypatch.setattr(plots, "save", lambda fig, path: saved.setdefault(path.name, fig))
    jamctl.design_protocol(jamctl.load_scene("protocol_robust", {"protocol.intervals": 8},
                                             psi_c=0.8))  # fmt: skip
    fig = saved["protocol.png"]
    title = fig.axes[0].get_title().replace("\n", " ")
    assert "nominal $r_g$ = 0.6" in title and r"$\psi_c$ = 0.8" in title
    assert "scenarios $r_g$ = 0.5–0.7 (9 verified)" in title
    ticks = [t.get_text() for t in fig.axes[1].get_xticklabels()]
    assert [float(t.rstrip("*")) for t in ticks] == sorted(float(t.rstrip("*")) for t in ticks)
    assert sum(t.endswith("*") for t in ticks) == 4
    legend = [t.get_text() for t in fig.axes[1].get_legend().get_texts()]
    assert "required margin 0.02" in legend
    _no_code(_texts(fig))


def test_fit_to_targets_names_what_was_fitted_and_each_target(monkeypatch):
    """fit.png of a fit to named targets: the free constants in the title, every target's tick
    in notation with its r_g, the fitted values with their intervals in the figure."""
    from jamctl.jobs import calibrate as job

    figs = []
    draw = job._plot
    monkeypatch.setattr(job, "_plot", lambda *a: figs.append(draw(*a)) or figs[-1])
    fit = jamctl.calibrate("letter_fit")
    fig = figs[0]
    texts = _texts(fig)
    assert texts[0].startswith(r"$\lambda_k$, $\psi_c$, $\eta_c$ fitted to 4 data points")
    ticks = [t.get_text() for t in fig.axes[0].get_xticklabels()]
    assert ticks[0] == "$\\tau_{cr}^{max}/\\tau_{cr}^s$\n($r_g$ = 0.6)"
    assert ticks[2] == "$\\gamma_{cr}$ at 1.1\n($r_g$ = 0.6)"
    box = " ".join(t.get_text() for t in fig.axes[0].texts)
    assert "95 %" in box and f"{fit['parameters']['psi_c']['value']:.4g}" in box
    _no_code(texts)


def test_ordered_parameter_gets_an_ordered_colormap():
    c = plots.ordered_colours([0.2, 0.5, 0.9])
    from matplotlib import colormaps

    assert np.allclose(c[0], colormaps["viridis"](0.0)) and np.allclose(
        c[-1], colormaps["viridis"](0.9)
    )


def test_protocol_figure_is_titled_by_the_parameters_run():
    """The design's figure, rebuilt from its JSON, names the shape and the constants run (here
    another psi_c), not the scene."""
    d = jamctl.design_protocol(jamctl.load_scene("protocol_least_work", psi_c=0.8,
                                                 **{"protocol.intervals": 12}))  # fmt: skip
    title = d.plot().axes[0].get_title()
    assert "$r_g$ = 0.6" in title and r"$\psi_c$ = 0.8" in title and "protocol_least" not in title
    assert f"{d.value:.5g}" in title
    _no_code(_texts(d.plot()))


def test_named_cases_and_layered_fields_are_titled_by_what_ran(tmp_path, monkeypatch):
    """A [[cases]] schedule's name is its legend (it once read "|tau_b| = ramp tau_cr^s"); a
    layered case's fields figure is titled by the parameters, the case and the model (it once
    read "layered_disordered_band, case 1.3": the scene's file name)."""
    scene = tmp_path / "s.toml"
    scene.write_text('description = "named"\n[parameters]\nrg = 0.6\ncells = 8\n'
                     '[solver]\nmodel = "layered"\n[[cases]]\nlabel = "ramp"\npre = 1.2\n'
                     'schedule = [[0.0, 1.2], [40.0, 1.3]]\n')  # fmt: skip
    res = jamctl.simulate(jamctl.load_scene(scene, accuracy="fast"))
    legend = [t.get_text() for t in res.plot().axes[0].get_legend().get_texts()]
    assert legend == ["ramp"]
    assert plots.case_words("1.13") == r"$|\tau_b|$ = 1.13 $\tau_{cr}^s$"
    saved = {}
    monkeypatch.setattr(plots, "save", lambda fig, path: saved.setdefault(path.name, fig))
    res.save(tmp_path / "out")
    title = saved["fields_ramp.png"].axes[0].get_title()
    assert "$r_g$ = 0.6" in title and "ramp" in title and "layered model, 8 cells" in title
    assert "s.toml" not in title and "case" not in title
    _no_code(_texts(saved["fields_ramp.png"]))
    # the same figures by name, as the other results' plot(name) (unknown names: NotFoundError)
    assert res.plot("fields_ramp.png").axes[0].get_title() == title
    assert res.plot("rate_strain.png").axes[0].get_title() == res.plot().axes[0].get_title()
    with pytest.raises(jamctl.errors.NotFoundError, match="figures: rate_strain.png, fields_ramp"):
        res.plot("fields.png")
