"""The jamming criterion, measured (``jamctl bench jamming``; docs: Simulate a reversal, *Jamming*).

1. How t_jam depends on ``jam_margin`` for beta < 1, = 1 and > 1: the strain-space time to the
   margin (:func:`jamctl.solvers.jamming.held_reversal`) for margins 1e-3 ... 1e-8, beside the
   IDAS run's t_jam where it is reachable (an independent second method).
2. The band scene at a level that jams part of the layer: which cells jam and when, for
   beta in {0.5, 1, 2}, and a check that no recorded flag contradicts its cell's own margin
   (margins from the NumPy transcription of Eq. 7, :mod:`jamctl.bench.baselines`).

mu_1 is chosen per beta so that the inertia number at a margin of 0.1 (p = sigma_n) is 1e-3,
``mu_1 = mu_s 0.1 / 1e-3^beta`` (38 at beta = 1, near the default 45.2): the rates are then
comparable across beta, and only the approach to jamming differs.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jamctl.bench import baselines
from jamctl.io.output import write_csv, write_json
from jamctl.io.scene import load_scene
from jamctl.io.schedule import Schedule
from jamctl.jobs.simulate import simulate_scene
from jamctl.model import strain
from jamctl.solvers import jamming

BETAS = (0.5, 1.0, 2.0)
MARGINS = (1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8)
#: IDAS runs check the strain-space time where it is below this (t_hat).
T_RUN_MAX = 2e4
#: Above the bulk's tau_cr^max (1.2227 at r_g = 0.6): only cells in the band can jam.
BAND_LEVEL = 1.23


def mu_1_for(beta: float, mu_s: float = 0.38) -> float:
    """mu_1 with inertia number 1e-3 at a margin of 0.1 (module docstring)."""
    return mu_s * 0.1 / 1e-3**beta


def _problems() -> Path:
    from jamctl.io.scene import BUNDLED

    return BUNDLED


def _run_fig4_case(beta, mu_1, eps, t_end):
    """The Fig. 4 1.1 reversal held to ``t_end`` through the public scene path: its summary."""
    over = [("beta", beta), ("mu_1", mu_1), ("jam_margin", eps), ("output_dt", t_end / 400)]
    sc = load_scene(_problems() / "fig4_double_reversal.toml", over)
    sc.cases = sc.cases[:1]
    sc.cases[0].schedule = Schedule.reversals(1.1, [0.0], t_end)
    return simulate_scene(sc, quiet=True, force=True)[1][0][4]


def margin_study(log) -> tuple[list[list], dict]:
    """t_jam against jam_margin (rows for the CSV) and the fitted dependence per beta."""
    a0 = strain.steady_state(0.6, -1.0)
    tau_s = strain.critical_shear(a0, -1.0, 0.6, 0.38, True)
    rows, fits = [], {}
    cases = [(b, mu_1_for(b)) for b in BETAS] + [(1.0, 45.2)]
    for beta, mu_1 in cases:
        ts = []
        for eps in MARGINS:
            h = jamming.held_reversal(a0, 1.0, 1.1, np.inf, tau_s, eps, 0.6, 0.38, mu_1, beta,
                                      10.0, True)  # fmt: skip
            t_run = None
            if h.t_at_margin < T_RUN_MAX and eps >= 1e-7:
                t_run = _run_fig4_case(beta, mu_1, eps, 1.25 * h.t_at_margin + 10)["t_jam"]
            rows.append([beta, mu_1, eps, h.gamma_cr, h.gamma_at_margin, h.t_at_margin, t_run,
                         None if t_run is None else abs(t_run / h.t_at_margin - 1)])  # fmt: skip
            ts.append(h.t_at_margin)
            log(f"beta {beta:g} mu_1 {mu_1:.4g} margin {eps:g}: t_jam {h.t_at_margin:.6g} "
                f"(strain space), {t_run if t_run is None else f'{t_run:.6g}'} (IDAS)")  # fmt: skip
        ts, le = np.log(np.array(ts)), np.log(np.array(MARGINS))
        key = f"beta={beta:g}, mu_1={mu_1:.4g}"
        slope = float(np.polyfit(le[-3:], ts[-3:], 1)[0])  # d ln t / d ln eps, small margins
        per_decade = float(np.mean(np.diff(np.exp(ts))[-3:]))  # t growth per decade of eps
        fits[key] = {
            "dlnt_dlneps_small_margins": slope,
            "expected_dlnt_dlneps": 1 - 1 / beta if beta < 1 else None,
            "t_growth_per_decade": per_decade,
            "t_ratio_1e-8_over_1e-3": float(np.exp(ts[-1] - ts[0])),
        }
    return rows, fits


def band_study(log, cells: int = 64, level: float = BAND_LEVEL) -> tuple[list[list], dict]:
    """Which cells of the band scene jam at ``level`` and when, for each beta; and the count
    of recorded flags that contradict their own margin (must be 0)."""
    rows, info = [], {}
    for beta in BETAS:
        over = [("cells", cells), ("beta", beta), ("mu_1", mu_1_for(beta))]
        sc = load_scene(_problems() / "layered_disordered_band.toml", over)
        sc.cases[0].schedule = Schedule.reversals(level, [0.0], 1500.0)
        _, runs = simulate_scene(sc, quiet=True, force=True)
        _, setup, tr, _d, summ = runs[0]
        bad = flag_contradictions(setup, tr)
        y = (np.arange(cells) + 0.5) * 2.0 / cells - 1.0
        first = {}
        for t, kind, idx in tr.events:
            for i in idx:
                if kind == "jam" and i not in first:
                    first[i] = t
        for i in sorted(first):
            rows.append([beta, i, y[i], first[i]])
        ts = sorted(first.values())
        info[f"beta={beta:g}"] = {
            "mu_1": mu_1_for(beta),
            "cells_jammed": len(first),
            "cells": cells,
            "jammed_at_reversal": sum(1 for t in ts if t == 0.0),
            "later_jams_t_range": [min(t for t in ts if t > 0), max(ts)]
            if any(t > 0 for t in ts)
            else None,
            "max_jammed_fraction": summ["max_jammed_fraction"],
            "min_margin_of_flowing_cells": summ["min_margin"],
            "jammed_y_range": [float(y[min(first)]), float(y[max(first)])] if first else None,
            "unjam_events": sum(1 for e in tr.events if e[1] == "unjam"),
            "flag_contradictions": bad,
        }
        log(f"band beta {beta:g}: {len(first)}/{cells} cells jam, {bad} contradictions")
    return rows, info


def flag_contradictions(setup, tr) -> int:
    """Recorded (row, cell) pairs whose flag contradicts the cell's own stress margin: a flowing
    cell with ``m <= eps``, or a jammed one with ``m > eps (1 + UNJAM_SLACK)``. Margins from the
    NumPy transcription of Eq. 7 (independent of the CasADi model)."""
    X = np.asarray(tr.x)[:, :-1].reshape(len(tr.t), setup.cells, 3)
    flow = np.asarray(tr.flow) > 0
    s = np.asarray(tr.sign)[:, None]
    eta = baselines.shape_functions(np.asarray(setup.rg))[2]
    tcr = baselines.critical_shear(X, s, eta[None, :], setup.mu_s, setup.coupling)
    m = np.abs(np.asarray(tr.level))[:, None] * setup.tau_scale / tcr - 1.0
    rows = slice(1, None)  # row 0 is the pre-shear's steady state
    eps = setup.jam_margin
    bad = (flow & (m <= eps)) | (~flow & (m > eps * (1 + jamming.UNJAM_SLACK)))
    return int(bad[rows].sum())


def run(out: Path, quiet: bool = False) -> dict:
    """Both studies; writes ``jam_margin.csv``, ``band_jams.csv``, ``jamming.json`` and
    ``jamming.png`` into ``out``."""
    from jamctl.io.progress import log as logger

    log = (lambda m: None) if quiet else (lambda m: logger.info("  " + m))
    mrows, fits = margin_study(log)
    brows, band = band_study(log)
    head = ["beta", "mu_1", "jam_margin", "gamma_cr", "gamma_at_margin", "t_jam_strain_space",
            "t_jam_idas", "rel_diff"]  # fmt: skip
    write_csv(out / "jam_margin.csv", head, mrows)
    write_csv(out / "band_jams.csv", ["beta", "cell", "y_over_H", "first_jam_t_hat"], brows)
    res = {"margin_dependence": fits, "band": {"level": BAND_LEVEL, **band}}
    diffs = [r[7] for r in mrows if r[7] is not None]
    res["idas_vs_strain_space_max_rel_diff"] = max(diffs) if diffs else None
    from jamctl.provenance import machine

    res["measured_on"] = machine()
    write_json(out / "jamming.json", res)
    _plot(out / "jamming.png", mrows, brows)
    return res


def _plot(path: Path, mrows, brows) -> None:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 4), layout="constrained")
    ax1, ax2 = fig.subplots(1, 2)
    for key in sorted({(r[0], r[1]) for r in mrows}):
        pts = np.array([(r[2], r[5]) for r in mrows if (r[0], r[1]) == key])
        ax1.loglog(pts[:, 0], pts[:, 1], "o-", label=f"beta {key[0]:g}, mu_1 {key[1]:.3g}")
    ax1.set(xlabel="jam_margin", ylabel="t_jam (strain space)", title="Fig. 4 case, 1.1")
    ax1.invert_xaxis()
    ax1.legend(fontsize=8)
    for beta in BETAS:
        pts = np.array([(r[2], r[3]) for r in brows if r[0] == beta]).reshape(-1, 2)
        ax2.plot(pts[:, 0], pts[:, 1], "o", label=f"beta {beta:g}")
    ax2.set(xlabel="y / H", ylabel="first jam, t_hat", title=f"band scene, level {BAND_LEVEL}")
    ax2.legend(fontsize=8)
    fig.savefig(path, dpi=110)
