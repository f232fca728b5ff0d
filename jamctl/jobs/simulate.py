"""``jamctl run``: the pipeline scene -> model -> reduction -> solver -> result files.

The result object (:func:`jamctl.api.simulate`) writes the files; this module runs the cases and
reports progress (a line on a terminal only: nothing is written to logs or pipes).
"""

from __future__ import annotations

import logging
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from jamctl.discretise import reduction
from jamctl.io.output import staged_output
from jamctl.io.scene import Scene
from jamctl.solvers import summary as results
from jamctl.solvers.simulate import run_timed

log = logging.getLogger("jamctl")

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
    """Progress of one case: a ``\\r`` line on a terminal (stderr is a TTY) every ~10 % once the
    case has run for 2 s, saying how far it is; nothing when stderr is a file or a pipe."""

    def __init__(
        self,
        label: str,
        t_end: float,
        quiet: bool = False,
        callback: Callable[[str, float], None] | None = None,
    ):
        self.label, self.t_end, self.callback = label, t_end, callback
        self.show = not quiet and sys.stderr.isatty()
        self.next = 0.1
        self.t0 = time.perf_counter()

    def __call__(self, t: float) -> None:
        if self.callback is not None:
            self.callback(self.label, t)
        if not self.show or t < self.next * self.t_end:
            return
        if time.perf_counter() - self.t0 < 2.0:  # short runs stay silent
            return
        while self.next * self.t_end <= t:
            self.next += 0.1
        sys.stderr.write(
            f"\r  case {self.label}: t_hat = {t:.0f}/{self.t_end:.0f} "
            f"({100 * t / self.t_end:.0f} %, {time.perf_counter() - self.t0:.1f} s)"
        )
        sys.stderr.flush()

    def done(self) -> None:
        if self.show and self.next > 0.1:
            sys.stderr.write("\n")


def simulate_scene(
    scene: Scene,
    force_model=None,
    force_orientation=None,
    quiet=False,
    progress: Callable[[str, float], None] | None = None,
):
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
        prog = Progress(case.label, case.schedule.t_end, quiet, progress)
        tr, wall = run_timed(setup, case.schedule, prog)
        prog.done()
        d = results.derived(setup, tr, case.schedule)
        summ = results.case_summary(setup, tr, case.schedule, d, case.label, wall)
        out.append((case, setup, tr, d, summ))
    return choice, out


def steady_info(scene: Scene, pre: float) -> dict:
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
    from jamctl.api import simulate

    result = simulate(scene, model=force_model, orientation=force_orientation, quiet=quiet)
    with staged_output(out) as stage:
        result.save(stage)
    if not quiet:
        for c in result.summary["cases"]:
            print(
                f"  {c['label']:>8}: jammed={c['jammed']!s:5} t_jam={_f(c['t_jam'])} "
                f"gamma_jam={_f(c['gamma_jam'])} gamma_cr={_f(c['gamma_cr'])} "
                f"t_unjam={_f(c['t_unjam'])} t_recover={_f(c['t_recover'])} "
                f"({c['wall_s']:.2f} s)",
                file=sys.stderr,
            )
    return result.summary


def _f(v):
    return "  null" if v is None else f"{v:.4g}"
