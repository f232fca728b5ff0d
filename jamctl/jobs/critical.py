"""Jobs on the strain-space model: critical-shear tables, Figs. 2 and 3, phase diagrams."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jamctl import provenance
from jamctl.io import plots
from jamctl.io import validate as v
from jamctl.io.output import write_csv, write_json
from jamctl.io.progress import log
from jamctl.io.scene import Scene, SceneError, merge_table
from jamctl.jobs.critical_record import critical_record
from jamctl.letter import LETTER
from jamctl.model import admissible
from jamctl.solvers.critical import Reversal
from jamctl.solvers.phase import Settings, boundary_chunk, preshear_chunk
from jamctl.solvers.sweep import run_sweep

CRITICAL_DEFAULTS = {
    "rg": [0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9],
    "gamma_end": 20.0,
    "levels": [1.1, 1.13],
    "pressure": "both",
    "points": 400,
}


def _spec(scene: Scene) -> dict:
    spec = merge_table(scene.path, "critical", scene.critical, CRITICAL_DEFAULTS)
    where = str(scene.path)
    if not isinstance(spec["rg"], list) or not spec["rg"]:
        raise SceneError(f"{where}: critical.rg: allowed: a non-empty list of numbers in (-1, 1)")
    for k, r in enumerate(spec["rg"]):
        v.number(f"critical.rg[{k}]", r, v.OPEN_UNIT, where)
        admissible.check_shapes([r], scene.parameters.shape_vector(), f"{where}: critical.rg[{k}]")
    if not isinstance(spec["levels"], list):
        raise SceneError(f"{where}: critical.levels: allowed: a list of numbers > 0")
    for k, lv in enumerate(spec["levels"]):
        v.number(f"critical.levels[{k}]", lv, v.POSITIVE, where)
    v.distinct_levels("critical.levels", spec["levels"], where)
    v.choice("critical.pressure", spec["pressure"], ("both", "coupled", "uncoupled"), where)
    v.number("critical.gamma_end", spec["gamma_end"], v.POSITIVE, where)
    v.number("critical.points", spec["points"], v.Range(10, 100000, integer=True), where)
    return spec


def run_critical_scene(scene: Scene, out: Path, quiet: bool = False) -> dict:
    """Figs. 2 and 3 for a list of shapes and both pressure readings, plus the Letter table."""
    spec = _spec(scene)
    P = scene.parameters
    readings = {"both": [True, False], "coupled": [True], "uncoupled": [False]}[spec["pressure"]]
    records, rows = [], []
    fig2, ax2 = plots.subplots(1, len(readings), figsize=(6 * len(readings), 4.5), squeeze=False)
    fig3, ax3 = plots.subplots(1, len(readings), figsize=(6 * len(readings), 4.5), squeeze=False)
    colours = dict(zip(spec["rg"], plots.ordered_colours(spec["rg"])))
    for j, coupling in enumerate(readings):
        for rg in spec["rg"]:
            tol = scene.solver["strain_tol"]
            R = Reversal(float(rg), P["mu_s"], coupling, tol=tol, shape=P.shape_vector())
            gam, tau, Ap, _ = R.curves(spec["gamma_end"], spec["points"])
            rec = critical_record(float(rg), spec["levels"], P["mu_s"], coupling, tol, reversal=R)
            records.append(rec)
            rows += [[rg, coupling, float(g), float(t), float(a)] for g, t, a in zip(gam, tau, Ap)]
            ax2[0, j].plot(gam, tau, color=colours[rg], label=rf"$r_g$ = {rg:g}")
            ax3[0, j].plot(gam, Ap, color=colours[rg], label=rf"$r_g$ = {rg:g}")
            if not quiet:
                g = rec["gamma_at_max"]
                at = "a strain not determined (flat)" if g is None else f"gamma = {g:.4f}"
                log.info(f"  rg={rg:g} coupling={coupling}: tau_cr^max/tau_cr^s = "
                         f"{rec['tau_cr_max_ratio']:.4f} at {at}")  # fmt: skip
        for ax, lab in ((ax2[0, j], r"$\tau_{cr}/\tau_{cr}^s$"), (ax3[0, j], r"$A_p/A_p^s$")):
            ax.set_xlabel(r"shear strain $\gamma$ after the reversal")
            ax.set_ylabel(lab)
            ax.set_title(plots.pressure_words(coupling), fontsize=9)
            ax.axhline(1.0, color="k", lw=0.5)
            ax.legend(fontsize=7, ncols=2)
        for lv in spec["levels"]:
            ax2[0, j].axhline(lv, color="grey", ls=":", lw=0.8)
            ax2[0, j].annotate(f"{lv:g}", (spec["gamma_end"], lv), fontsize=7, color="grey",
                               ha="right", va="bottom")  # fmt: skip
    base = {k: v for k, v in dict(P).items() if k != "normal_stress_coupling"}
    for fig, name, what in ((fig2, "fig2_tau_cr.png", r"critical shear $\tau_{cr}/\tau_{cr}^s$"),
                            (fig3, "fig3_A_p.png", r"shear ordering $A_p/A_p^s$")):  # fmt: skip
        extra = plots.parameter_title({k: v for k, v in base.items() if k != "rg"}, flow=False)
        fig.suptitle(plots.wrap(f"{what} after a reversal" + (f"; {extra}" if extra else ""),
                                110), fontsize=9)  # fmt: skip
        plots.save(fig, out / name)
    write_csv(
        out / "curves.csv",
        ["rg", "normal_stress_coupling", "gamma", "tau_cr_ratio", "A_p_ratio"],
        rows,
    )
    comparison = letter_comparison(records)
    summary = {
        "scene": scene.name,
        "description": scene.description,
        "model": "strain",
        "parameters": {"mu_s": P["mu_s"]},
        "critical": records,
        "letter_comparison": comparison,
        "provenance": provenance.block(
            provenance.from_parameters(P, flow=False),
            {**spec, "strain_tol": scene.solver["strain_tol"]},
        ),
    }
    write_json(out / "summary.json", summary)
    return summary


def letter_comparison(records: list[dict]) -> list[dict]:
    """The Letter's numbers beside jamctl's, for each pressure reading in ``records``."""
    out = []
    for coupling in sorted({r["normal_stress_coupling"] for r in records}, reverse=True):
        rs = [r for r in records if r["normal_stress_coupling"] == coupling]
        at = {round(r["rg"], 10): r for r in rs}
        r6 = at.get(0.6)
        most = max(rs, key=lambda r: r["tau_cr_max_ratio"])
        least = min(rs, key=lambda r: r["tau_cr_max_ratio"])
        row = {
            "normal_stress_coupling": coupling,
            "rg_most_hardening": most["rg"],
            "least_hardening": least["tau_cr_max_ratio"] - 1,
            "least_hardening_rg": least["rg"],
        }
        if r6:
            row.update(
                {
                    "tau_cr_max_ratio": r6["tau_cr_max_ratio"],
                    "tau_cr_min_ratio": r6["tau_cr_min_ratio"],
                    "gamma_cr_1.1": r6["gamma_cr"].get("1.1"),
                    "gamma_cr_1.13": r6["gamma_cr"].get("1.13"),
                }
            )
        out.append({"quantity_letter": LETTER, "jamctl": row})
    return out


def phase_diagram(
    out: Path,
    rg_min: float,
    rg_max: float,
    points: int,
    level_min: float,
    level_max: float,
    level_points: int,
    gamma0_max: float,
    gamma0_points: int,
    settings: Settings,
    executor: str = "serial",
    scheduler=None,
    workers=None,
    quiet: bool = False,
    uncertainty=None,
    samples: int = 200,
    seed: int = 0,
) -> dict:
    """Phase diagrams (a) and (b) of :mod:`jamctl.phase`: CSV, PNG and a JSON summary; with
    ``uncertainty`` (:class:`jamctl.solvers.uncertainty.Uncertainty`) the boundary's band."""
    rgs = np.linspace(rg_min, rg_max, points)
    if rg_min < 0 < rg_max:  # continuation does not cross r_g = 0 (no hardening there)
        rgs = np.r_[rgs[rgs < 0][::-1], rgs[rgs >= 0]]
    levels = list(np.linspace(level_min, level_max, level_points))
    items = [(float(r), levels, settings) for r in rgs]
    bnd = run_sweep(
        boundary_chunk, items, executor, scheduler, workers, chunk=16, label="boundary", quiet=quiet
    )
    bnd.sort(key=lambda r: r["rg"])
    write_csv(
        out / "phase_boundary.csv",
        ["rg", "tau_cr_max_ratio", "gamma_at_max", "solve"],
        [[b["rg"], b["tau_cr_max_ratio"], b["gamma_at_max"], b["solve"]] for b in bnd],
    )
    write_csv(
        out / "phase_map.csv",
        ["rg", "tau_b_ratio", "jams", "gamma_cr"],
        [
            [b["rg"], float(lv), g is not None, "" if g is None else g]
            for b in bnd
            for lv, g in zip(levels, b["gamma_cr"])
        ],
    )
    g0s = np.linspace(0.0, gamma0_max, gamma0_points)
    rg2 = np.linspace(max(rg_min, 0.05), rg_max, max(5, points // 2))
    pre = run_sweep(
        preshear_chunk,
        [(float(g), float(r), settings) for g in g0s for r in rg2],
        executor,
        scheduler,
        workers,
        chunk=16,
        label="pre-shear",
        quiet=quiet,
    )
    write_csv(
        out / "preshear_threshold.csv",
        ["gamma0", "rg", "threshold_ratio", "threshold_over_pre", "gamma_at_max"],
        [
            [p["gamma0"], p["rg"], p["threshold_ratio"], p["threshold_over_pre"], p["gamma_at_max"]]
            for p in pre
        ],
    )
    _plot_phase(out, bnd, levels, pre, g0s, rg2, settings)
    summary = {
        "rg": [b["rg"] for b in bnd],
        "tau_cr_max_ratio": [b["tau_cr_max_ratio"] for b in bnd],
        "solves": {k: sum(b["solve"] == k for b in bnd) for k in ("continuation", "bracketed")},
        "normal_stress_coupling": settings.coupling,
        "mu_s": settings.mu_s,
        "executor": executor,
        "provenance": provenance.block(
            provenance.model(settings.shape, settings.mu_s, settings.coupling),
            {
                "rg": [rg_min, rg_max, points],
                "levels": [level_min, level_max, level_points],
                "gamma0": [0.0, gamma0_max, gamma0_points],
                "tol": settings.tol,
                "executor": executor,
            },
        ),  # fmt: skip
    }
    if uncertainty is not None:
        summary["uncertainty"] = _uncertainty(out, bnd, settings, uncertainty, samples, seed,
                                              executor, scheduler, workers, quiet)  # fmt: skip
    write_json(out / "phase_diagram.json", summary)
    return summary


def _uncertainty(out, bnd, st, unc, samples, seed, executor, scheduler, workers, quiet) -> dict:
    """The boundary's band, linearised and sampled: CSV, PNG and the summary entry."""
    from jamctl.solvers import uncertainty as U

    rgs = [b["rg"] for b in bnd]
    base = U.base_vector(0.0, st.mu_s, st.coupling, st.shape)
    b = U.boundary_band(rgs, base, unc, samples, seed, executor, scheduler, workers, quiet)
    z = 1.959963984540054
    rows = [
        [r, n, s, n - z * s, n + z * s, m, ss, lo, hi]
        for r, n, s, m, ss, lo, hi in zip(b["rg"], b["nominal"], b["linear_sd"], b["sample_mean"],
                                         b["sample_sd"], b["sample_q025"], b["sample_q975"])
    ]  # fmt: skip
    write_csv(out / "phase_uncertainty.csv", ["rg", "tau_cr_max_ratio", "linear_sd",
              "linear_lo95", "linear_hi95", "sample_mean", "sample_sd", "sample_q025",
              "sample_q975"], rows)  # fmt: skip
    who = plots.parameter_title(_settings_keys(st), flow=False)
    plots.save(_plot_band(b, unc, z, who), out / "phase_uncertainty.png")
    ratio = b["sample_sd"] / np.where(b["linear_sd"] > 0, b["linear_sd"], np.nan)
    return {
        "source": unc.source,
        "parameters": dict(zip(unc.names, unc.mean.tolist())),
        "covariance": unc.cov.tolist(),
        "samples": b["samples"],
        "truncated_mass": b["truncated_mass"],
        "truncation": "draws outside the admissible set (scene ranges, 0 <= eta < 1 over the "
        "r_g range) are rejected: the normal distribution truncated to it",
        "failed_samples": b["failed_samples"],
        "max_rel_diff_sd_sampled_vs_linear": (
            float(np.nanmax(np.abs(ratio - 1))) if np.isfinite(ratio).any() else None
        ),
        "seed": seed,
    }


def _plot_phase(out, bnd, levels, pre, g0s, rg2, st):
    rg = np.array([b["rg"] for b in bnd])
    G = np.array([[np.nan if g is None else g for g in b["gamma_cr"]] for b in bnd]).T
    tau_max = [b["tau_cr_max_ratio"] for b in bnd]
    title = plots.parameter_title(_settings_keys(st), flow=False)
    plots.save(plots.phase_map(rg, levels, G, tau_max, st.coupling, title),
               out / "phase_diagram.png")  # fmt: skip
    T = np.array([p["threshold_ratio"] for p in pre]).reshape(len(g0s), len(rg2))
    plots.save(plots.preshear(rg2, g0s, T, title), out / "preshear_threshold.png")


def _settings_keys(st: Settings) -> dict:
    """The scene keys of strain-space settings (for titles): mu_s, the coupling, Eq. (5)."""
    from jamctl.provenance import model, scene_keys

    return scene_keys(model(st.shape, st.mu_s, st.coupling))


@plots.styled
def _plot_band(b: dict, unc, z: float, who: str):
    """The boundary with its bands (top) and the bands' deviation from the boundary (bottom:
    a band of sd 1e-4 on a 1.0-1.26 axis would be invisible above); ``who``: the parameters
    run (:func:`jamctl.io.plots.parameter_title`)."""
    fig, (ax, dev) = plots.subplots(2, 1, figsize=(7, 6), sharex=True,
                                    gridspec_kw={"height_ratios": [2, 1]})  # fmt: skip
    rg, nom = np.array(b["rg"]), np.asarray(b["nominal"])
    lo, hi, sd = np.asarray(b["sample_q025"]), np.asarray(b["sample_q975"]), b["linear_sd"]
    ax.fill_between(rg, lo, hi, alpha=0.3, color="C0", label="sampled 95 %")
    ax.plot(rg, nom, "k-", label=r"$\tau_{cr}^{max}/\tau_{cr}^s$ at the mean")
    ax.set_ylabel(r"jamming threshold $\tau_{cr}^{max}/\tau_{cr}^s$")
    names = ", ".join(f"${plots.SYMBOLS.get(n, n)}$" for n in unc.names)
    ax.set_title(plots.wrap(f"jamming boundary with the uncertainty of {names} "
                            f"({b['samples']} draws); {who}"))  # fmt: skip
    ax.legend(fontsize=8)
    dev.fill_between(rg, lo - nom, hi - nom, alpha=0.3, color="C0", label="sampled 95 %")
    dev.plot(rg, z * sd, "k--", lw=0.8, label="linearised 95 %")
    dev.plot(rg, -z * sd, "k--", lw=0.8)
    dev.axhline(0, color="k", lw=0.5)
    dev.set(xlabel=r"aspect ratio $r_g$", ylabel="deviation from the mean")
    dev.legend(fontsize=7)
    return fig
