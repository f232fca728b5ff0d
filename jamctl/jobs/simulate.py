"""``jamctl run``: the pipeline scene -> model -> reduction -> solver -> result files."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from jamctl.discretise import reduction
from jamctl.io.output import staged_output, write_csv, write_json
from jamctl.io.scene import Scene
from jamctl.solvers import summary as results
from jamctl.solvers.simulate import run_timed

SUMMARY_KEYS = (
    "rg",
    "mu_s",
    "mu_1",
    "beta",
    "H_over_d",
    "alpha",
    "normal_stress_coupling",
    "cells",
)


class Progress:
    """A progress line on stderr every ~10 % of a case, once a case has run for 2 s."""

    def __init__(self, label: str, t_end: float, quiet: bool = False):
        self.label, self.t_end, self.quiet = label, t_end, quiet
        self.next = 0.1
        self.t0 = time.perf_counter()

    def __call__(self, t: float) -> None:
        if self.quiet or t < self.next * self.t_end:
            return
        if time.perf_counter() - self.t0 < 2.0:  # short runs stay silent
            return
        while self.next * self.t_end <= t:
            self.next += 0.1
        print(
            f"  case {self.label}: t_hat = {t:.0f}/{self.t_end:.0f} "
            f"({100 * t / self.t_end:.0f} %, {time.perf_counter() - self.t0:.1f} s)",
            file=sys.stderr,
            flush=True,
        )


def simulate_scene(scene: Scene, force_model=None, force_orientation=None, quiet=False):
    """Run every case of a simulate scene; returns ``(choice, [(case, setup, traj, derived,
    summary)])``."""
    choice = reduction.choose(scene, force_model, force_orientation)
    if not quiet:
        print(
            f"jamctl: {scene.name}: model {choice.model} ({choice.orientation}): {choice.reason}",
            file=sys.stderr,
        )
    out = []
    for case in scene.cases:
        setup = reduction.build_setup(scene, choice, case.schedule.pre)
        prog = Progress(case.label, case.schedule.t_end, quiet)
        tr, wall = run_timed(setup, case.schedule, prog)
        d = results.derived(setup, tr, case.schedule)
        summ = results.case_summary(setup, tr, case.schedule, d, case.label, wall)
        out.append((case, setup, tr, d, summ))
    return choice, out


def write_simulation(scene: Scene, choice, runs, out_dir: Path) -> dict:
    """summary.json, timeseries.csv (and fields.csv for layered runs) and PNG plots."""
    P = scene.parameters
    summary = {
        "scene": scene.name,
        "description": scene.description,
        "model": choice.model,
        "orientation": choice.orientation,
        "model_reason": choice.reason,
        "cells": runs[0][1].cells,
        "parameters": {k: P[k] for k in SUMMARY_KEYS},
        "solver": dict(scene.solver),
        "tau_cr_s": runs[0][1].tau_scale,
        "steady_state": _steady_info(scene, runs[0][0].schedule.pre),
        "jam_criterion": (
            f"a cell is jammed when its shear rate is <= "
            f"{scene.solver['jam_rate_fraction']:g} x the steady rate before the "
            "reversal; it is then frozen exactly"
        ),
        "cases": [r[4] for r in runs],
    }
    write_json(out_dir / "summary.json", summary)
    rows = []
    for case, _setup, _tr, d, _ in runs:
        for k in range(len(d["t"])):
            rows.append(
                [
                    case.label,
                    float(d["t"][k]),
                    float(d["level"][k]),
                    float(d["shear_rate"][k]),
                    float(d["gamma"][k]),
                    float(d["A_p"][k]),
                    float(d["tau_cr_ratio"][k]),
                    float(d["jammed_fraction"][k]),
                ]
            )
    write_csv(
        out_dir / "timeseries.csv",
        [
            "case",
            "t_hat",
            "tau_b_ratio",
            "shear_rate",
            "gamma",
            "A_p",
            "tau_cr_ratio",
            "jammed_fraction",
        ],
        rows,
    )
    results.plot_rate_strain(
        out_dir / "rate_strain.png",
        [(r[0].label, r[3]) for r in runs],
        f"{scene.name}: {scene.description}"[:110],
    )
    if choice.model == "layered":
        y = reduction.cell_centres(runs[0][1].cells)
        frows = []
        for case, setup, _tr, d, _ in runs:
            for k in range(len(d["t"])):
                for i in range(setup.cells):
                    frows.append(
                        [
                            case.label,
                            float(d["t"][k]),
                            float(y[i]),
                            float(d["field_rate"][k, i]),
                            float(d["field_A_p"][k, i]),
                        ]
                    )
            results.plot_fields(
                out_dir / f"fields_{_safe(case.label)}.png",
                d,
                y,
                f"{scene.name}, case {case.label}",
            )
        write_csv(out_dir / "fields.csv", ["case", "t_hat", "y_over_H", "shear_rate", "A_p"], frows)
    return summary


def _steady_info(scene: Scene, pre: float) -> dict:
    """The pre-reversal steady state (Newton) with its stability eigenvalues (per unit strain)."""
    from jamctl.model import strain

    s = float(np.sign(pre))
    a, _ = reduction.reference_state(scene, s)
    eig = strain.stability(a, scene.parameters["rg"], s)
    return {
        "A_xx_A_yy_A_xy": a.tolist(),
        "direction": s,
        "eigenvalues": [[float(e.real), float(e.imag)] for e in eig],
        "stable": bool(np.all(eig.real < 0)),
    }


def _safe(label: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in label)


def run_scene(
    scene: Scene, out: str | Path, force_model=None, force_orientation=None, quiet=False
) -> dict:
    """Run a scene and write its result files into ``out`` (atomically)."""
    if scene.kind == "protocol":
        from jamctl.solvers.protocol import run_protocol

        with staged_output(out) as stage:
            return run_protocol(scene, stage, quiet=quiet)
    if scene.kind == "critical":
        from jamctl.jobs.critical import run_critical_scene

        with staged_output(out) as stage:
            return run_critical_scene(scene, stage, quiet=quiet)
    choice, runs = simulate_scene(scene, force_model, force_orientation, quiet)
    with staged_output(out) as stage:
        summary = write_simulation(scene, choice, runs, stage)
    if not quiet:
        for c in summary["cases"]:
            print(
                f"  {c['label']:>8}: jammed={c['jammed']!s:5} t_jam={_f(c['t_jam'])} "
                f"gamma_jam={_f(c['gamma_jam'])} gamma_cr={_f(c['gamma_cr'])} "
                f"t_unjam={_f(c['t_unjam'])} t_recover={_f(c['t_recover'])} "
                f"({c['wall_s']:.2f} s)",
                file=sys.stderr,
            )
    return summary


def _f(v):
    return "  null" if v is None else f"{v:.4g}"
